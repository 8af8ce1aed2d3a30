//! slds-learn (under construction).
