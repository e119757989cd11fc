//! The error type of the DP engine: every variant names the stage, state or control at fault.

/// Errors of the dynamic-programming engine.
///
/// Stage `k` means the transition from time index `k` to `k + 1` (so stages run `0..N`);
/// state and control indices are linear indices into the stage's state grid and candidate list.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DpError {
    /// A grid has no points (or a discrete dimension has size zero).
    #[error("empty grid: {what}")]
    EmptyGrid { what: String },
    /// A grid is malformed (non-finite, not strictly increasing, min >= max, ...).
    #[error("invalid grid {what}: {reason}")]
    InvalidGrid { what: String, reason: String },
    /// The problem has zero stages, or zero controls.
    #[error("empty problem: {what}")]
    EmptyProblem { what: String },
    /// A vector has the wrong length (state, control, terminal specification, table).
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension { what: String, expected: usize, got: usize },
    /// No control sequence from the initial state reaches a state with finite terminal cost.
    ///
    /// `stage` is where feasibility is lost: during the backward pass, the latest stage at which no
    /// grid state has a finite cost-to-go; for a given initial state, the first stage whose
    /// forward-reachable set (grid-snapped) is empty, or `N` when every stage is reachable but
    /// the final-state condition is not.
    #[error("infeasible: no admissible trajectory, feasibility lost at stage {stage} of {stages}")]
    Infeasible { stage: usize, stages: usize },
    /// No trajectory of the multi-mode DP starts from the given initial mode and state.
    ///
    /// `stage` is the first stage whose forward-reachable set from (`mode`, `x_0`) (grid-snapped)
    /// is empty, or `N` when every stage is reachable but no final state qualifies.
    #[error(
        "infeasible: no admissible trajectory from initial mode {mode}, feasibility lost at stage {stage} of {stages}"
    )]
    InfeasibleFrom { stage: usize, stages: usize, mode: usize },
    /// The problem described its modes inconsistently (a switch to a mode that does not exist, a
    /// duplicate or NaN switch, a mode without controls, ...).
    #[error("invalid mode data at stage {stage}, mode {mode}: {message}")]
    Mode { stage: usize, mode: usize, message: String },
    /// The storage a solve needs cannot be represented or allocated (the message gives the sizes).
    #[error("memory: {0}")]
    Memory(String),
    /// The problem produced NaN where a number was required.
    #[error("NaN in {what} at stage {stage}, state index {state}, control index {control}")]
    NaN {
        what: String,
        stage: usize,
        state: usize,
        control: usize,
    },
    /// The initial state lies outside the state grid (or a discrete coordinate is not an index).
    #[error("initial state coordinate {dim} = {value} is outside the grid [{min}, {max}]")]
    OutOfGrid { dim: usize, value: f64, min: f64, max: f64 },
    /// A combination of options the engine does not implement (the message says which).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The tables of the problem would not fit in memory (or their size overflows).
    #[error("the DP needs {what}, which cannot be allocated")]
    TooLarge { what: String },
    /// An error reported by the problem itself (e.g. a map lookup failed).
    #[error("problem error at stage {stage}: {message}")]
    Problem { stage: usize, message: String },
}
