//! affectrl
