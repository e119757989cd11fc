//! Deterministic dynamic programming (paper Section 3.9).
#![forbid(unsafe_code)]
