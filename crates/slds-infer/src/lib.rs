//! slds-infer (under construction).
