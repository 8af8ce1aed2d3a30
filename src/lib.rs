//! `slds`: switching linear dynamic systems.
//!
//! This root crate re-exports the layered library crates so a user can depend
//! on one crate; each layer can also be used on its own.
pub use slds_figure as figure;
pub use slds_gauss as gauss;
pub use slds_infer as infer;
pub use slds_learn as learn;
pub use slds_markov as markov;

pub mod io;

pub mod fixtures;
