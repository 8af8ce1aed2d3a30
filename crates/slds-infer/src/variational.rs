//! Structured variational inference (slds-math §6).

use ndarray::ArrayView2;

use crate::config::VariationalConfig;
use crate::engine::{Engine, EngineKind, SldsPosterior};
use crate::{InferError, SldsModel};

impl Engine for VariationalConfig {
    fn kind(&self) -> EngineKind {
        EngineKind::Variational
    }
    fn infer(&self, _model: &SldsModel, _y: ArrayView2<f64>) -> Result<SldsPosterior, InferError> {
        Err(InferError::InvalidConfig {
            param: "engine",
            reason: "variational engine not implemented yet".into(),
        })
    }
}
