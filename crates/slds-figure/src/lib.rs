//! slds-figure (under construction).
