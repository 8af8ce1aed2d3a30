//! slds-gauss (under construction).
