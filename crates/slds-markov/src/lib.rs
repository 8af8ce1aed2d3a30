//! slds-markov (under construction).
