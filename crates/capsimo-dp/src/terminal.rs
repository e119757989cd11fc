//! Terminal conditions of the backward recursion: the penalty of paper eq. 20, an exact final-state
//! window handled by boundary lines, or explicit values.

/// The terminal cost-to-go `J_N`.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Terminal {
    /// Paper eq. 20: `J_N(x) = Σ_d weight[d] (x_d - target[d])²`, `+inf` where some
    /// `x_d ∉ [lower[d], upper[d]]`; evaluated at the grid nodes and interpolated linearly. All four
    /// vectors have one entry per state dimension (discrete ones take index values; weight 0 ignores
    /// a dimension). The final state is only approximately reached (a large weight tightens it).
    Penalty {
        target: Vec<f64>,
        weight: Vec<f64>,
        lower: Vec<f64>,
        upper: Vec<f64>,
    },
    /// Exact final state for one continuous state: `x_N ∈ [lower, upper]` (`lower == upper` allowed)
    /// with cost `weight (x_N - target)²` inside, enforced with the boundary-line method so that the
    /// forward pass ends inside the window and interpolation next to the infeasible region is exact.
    BoundaryLine {
        lower: f64,
        upper: f64,
        target: f64,
        weight: f64,
    },
    /// Final window `x_N,d ∈ [lower[d], upper[d]]` for any number of dimensions by the level-set
    /// method of Elbert, Ebbesen & Guzzella (2013) (generic engine only): besides `J` the engine
    /// propagates a level-set function (the largest bound violation, in cells, interpolated linearly),
    /// so the cost-to-go stays finite and unpolluted next to the infeasible region; a control is
    /// admissible when it lands where the level set is `<= SNAP`. Cost inside: `Σ weight (x - target)²`.
    LevelSet {
        lower: Vec<f64>,
        upper: Vec<f64>,
        target: Vec<f64>,
        weight: Vec<f64>,
    },
    /// `J_N` at every grid state (linear index order of the grid), `+inf` = infeasible.
    Values(Vec<f64>),
}

impl Terminal {
    /// The penalty `Σ weight[d] (x_d - target[d])²` without bounds.
    pub fn penalty(target: Vec<f64>, weight: Vec<f64>) -> Self {
        let n = target.len();
        Terminal::Penalty {
            target,
            weight,
            lower: vec![f64::NEG_INFINITY; n],
            upper: vec![f64::INFINITY; n],
        }
    }
    /// Final state exactly `x_f` (boundary lines, one continuous state).
    ///
    /// With a finite control set only states from which some control sequence lands exactly on
    /// `x_f` are feasible: right for lattice problems (transitions onto grid nodes). For continuous
    /// dynamics (a SOC) use [`Terminal::window`] with a half-width at least half the spacing of the
    /// landings of neighbouring controls, else the feasible set falls apart into patches.
    pub fn exact(x_f: f64) -> Self {
        Terminal::BoundaryLine {
            lower: x_f,
            upper: x_f,
            target: x_f,
            weight: 0.0,
        }
    }
    /// Final state anywhere in the box `[lower, upper]` at no cost (level sets, generic engine, any dims).
    pub fn level_set(lower: Vec<f64>, upper: Vec<f64>) -> Self {
        let n = lower.len();
        Terminal::LevelSet {
            lower,
            upper,
            target: vec![0.0; n],
            weight: vec![0.0; n],
        }
    }
    /// Final state anywhere in `[lower, upper]` at no cost (boundary lines, one continuous state).
    pub fn window(lower: f64, upper: f64) -> Self {
        Terminal::BoundaryLine {
            lower,
            upper,
            target: 0.5 * (lower + upper),
            weight: 0.0,
        }
    }
}

impl Terminal {
    /// The terminal cost formula at an arbitrary state, ignoring bounds (`None` for [`Terminal::Values`]).
    /// The forward passes report it where the interpolated `J_N` is finite, so that a trajectory's
    /// cost is the true cost of what it did rather than a grid interpolation.
    pub(crate) fn formula(&self, x: &[f64]) -> Option<f64> {
        match self {
            Terminal::Penalty { target, weight, .. } => Some(
                x.iter()
                    .zip(target)
                    .zip(weight)
                    .filter(|(_, w)| **w != 0.0)
                    .map(|((x, t), w)| w * (x - t).powi(2))
                    .sum(),
            ),
            Terminal::BoundaryLine { target, weight, .. } => Some(weight * (x[0] - target).powi(2)),
            Terminal::LevelSet { target, weight, .. } => Some(
                x.iter()
                    .zip(target)
                    .zip(weight)
                    .filter(|(_, w)| **w != 0.0)
                    .map(|((x, t), w)| w * (x - t).powi(2))
                    .sum(),
            ),
            Terminal::Values(_) => None,
        }
    }
}
