//! Visual-servo controllers behind one trait (thesis-facts §6): proportional IBVS, quasi-Newton,
//! robust adaptive. Issue #7.
