//! The progress hook of map generation: the library reports, its caller (the
//! CLI's progress bar, a log, a test) decides what to show and whether to stop.

use super::grid::MapKind;

/// A progress report: grid points covered so far of the total for the current
/// map and round, with simulated model time and an estimate of the time left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub map: MapKind,
    /// Refinement round (0 = the first grid).
    pub round: usize,
    /// Grid points covered (simulated, pruned or loaded from the journal).
    pub points_done: usize,
    pub points_total: usize,
    /// Chains finished of the total.
    pub chains_done: usize,
    pub chains_total: usize,
    /// Model time simulated so far in this round [s].
    pub simulated_s: f64,
    /// Wall time of this round so far [s].
    pub elapsed_s: f64,
    /// Estimated wall time left in this round [s] (NaN before the first chain ends).
    pub eta_s: f64,
}

/// Observer of map generation. Methods are called from worker threads, so an
/// implementation must be cheap and thread-safe; all have no-op defaults.
pub trait Observer: Sync {
    /// A phase begins (e.g. "f_em round 1: 1234 chains").
    fn phase(&self, _message: &str) {}
    /// Progress after each finished chain.
    fn progress(&self, _p: &Progress) {}
    /// Asked before each chain starts: true stops the generation cleanly
    /// (finished chains are kept in the journal, the call returns an error).
    fn should_stop(&self) -> bool {
        false
    }
    /// Something the user should know (unsettled points, refinement decisions).
    fn note(&self, _message: &str) {}
}

/// An observer that shows nothing and never stops.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {}
