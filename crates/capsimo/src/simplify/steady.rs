//! Steady-state detection for map generation (paper Section 3.5): the T-test
//! variant with its recursive window update (eq. 12–15) and Dempster's rule of
//! combination over the observed signals (eq. 16), plus the naive derivative
//! test (eq. 17) that the paper compares it with.
//!
//! # What is computed
//!
//! Samples `z(t_k)` arrive once per communication interval `h`. For each
//! observed signal `j` the detector keeps the sum of the last `N_w` absolute
//! differences `S_j = Σ |Δz_j|` and updates it recursively (eq. 15: add the
//! newest difference, drop the oldest). The steady-state index is
//!
//! ```text
//! α_j = S_j / (h · K_j),   K_j = N_w · z_j,max            (eq. 12–15)
//! ```
//!
//! i.e. the window mean of `|ż_j| / z_j,max` in 1/s, exactly the `1/(hK)`
//! scaling of eq. 15, and on the same scale as the derivative test (eq. 17),
//! so one ε serves both. `β = 1 − Π_j (1 − α_j)^{θ_j / Σθ}` (eq. 16) and the
//! system is steady when `β ≤ ε` over a full window.
//!
//! # Choices the paper leaves open (documented here, tested below)
//!
//! * **z_j,max** (eq. 13, "found automatically"): the running maximum of
//!   `|z_j|` over all samples since the last [`SteadyStateDetector::reset`]
//!   (i.e. since the grid point started), but at least `z_floor_j`. The floor
//!   keeps a signal that is ~0 (fuel flow in electric mode, speed at standstill)
//!   from dividing by zero: such a signal is judged on its absolute changes per
//!   second relative to the floor. The normalisation is applied when α is
//!   read, so a growing z_max rescales the whole window consistently.
//! * **Full window**: the first answer comes after `N_w` differences, i.e. on
//!   the `(N_w + 1)`-th sample after a reset; before that `β = 1`.
//! * **α_j > 1** (a violent transient) is clamped to 1 in eq. 16 ("certainly not
//!   steady"), which keeps the fractional powers real.
//! * **Non-finite samples** make their signal count as not steady (`α_j = 1`)
//!   until the differences involving them have left the window.
//! * **θ_j = 0** removes signal `j` from the combination.
//! * The running sum is recomputed exactly once per window turnover, so
//!   round-off of the recursive update cannot accumulate over long runs.
//!
//! # Known limitation (inherent to eq. 13)
//!
//! The normalisation is relative: a ramp slower than `ε · z_max` per second
//! reads as steady. A ramp from 0 has `α = 1/t`, so it is never steady within
//! `1/ε` seconds (1000 s with the default ε), far beyond a grid point's cap.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Default floor of `z_j,max` (SI units of the signal).
pub const DEFAULT_Z_FLOOR: f64 = 1e-9;

/// Parameters of the steady-state detector. Defaults are the paper's:
/// `N_w = 10`, `ε = 1e-3`, `θ_j = 1`.
///
/// Field names match `study::SteadySettings` (plus `z_floor`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadyParams {
    /// Window size N_w in samples (≥ 2).
    pub window: usize,
    /// Tolerance ε on β, in (0, 1).
    pub tolerance: f64,
    /// Significances θ_j, one per observed signal, each finite and ≥ 0, not all
    /// zero; empty = all 1.
    pub significance: Vec<f64>,
    /// Floor of z_j,max: empty = [`DEFAULT_Z_FLOOR`] for every signal, one value
    /// = that value for every signal, else one per signal; each finite and > 0.
    pub z_floor: Vec<f64>,
}

impl Default for SteadyParams {
    fn default() -> Self {
        SteadyParams {
            window: 10,
            tolerance: 1e-3,
            significance: Vec::new(),
            z_floor: Vec::new(),
        }
    }
}

impl From<&crate::study::SteadySettings> for SteadyParams {
    fn from(s: &crate::study::SteadySettings) -> Self {
        SteadyParams {
            window: s.window,
            tolerance: s.tolerance,
            significance: s.significance.clone(),
            z_floor: Vec::new(),
        }
    }
}

const FILE: &str = "steady-state detector";

impl SteadyParams {
    /// Checks the parameters on their own (not against a signal count).
    pub fn validate(&self) -> Result<()> {
        if self.window < 2 {
            return Err(Error::config(
                FILE,
                "window",
                format!("must be at least 2 samples, got {}", self.window),
            ));
        }
        check_tolerance(self.tolerance)?;
        if let Some((j, t)) = self
            .significance
            .iter()
            .enumerate()
            .find(|(_, t)| !(t.is_finite() && **t >= 0.0))
        {
            return Err(Error::config(
                FILE,
                "significance",
                format!("θ_{j} = {t} must be finite and ≥ 0"),
            ));
        }
        if !self.significance.is_empty() && self.significance.iter().all(|t| *t == 0.0) {
            return Err(Error::config(FILE, "significance", "θ must not be all zero"));
        }
        if let Some((j, f)) = self
            .z_floor
            .iter()
            .enumerate()
            .find(|(_, f)| !(f.is_finite() && **f > 0.0))
        {
            return Err(Error::config(
                FILE,
                "z_floor",
                format!("floor #{j} = {f} must be finite and > 0"),
            ));
        }
        Ok(())
    }

    /// Validates and expands θ (normalised to sum 1) and the floors for `n` signals.
    fn expand(&self, n: usize) -> Result<(Vec<f64>, Vec<f64>)> {
        self.validate()?;
        if n == 0 {
            return Err(Error::config(FILE, "signals", "at least one observed signal is needed"));
        }
        let theta = match self.significance.len() {
            0 => vec![1.0; n],
            m if m == n => self.significance.clone(),
            m => {
                return Err(Error::config(
                    FILE,
                    "significance",
                    format!("{m} values for {n} observed signals (give one per signal, or none for all 1)"),
                ))
            }
        };
        let total: f64 = theta.iter().sum();
        let weights = theta.iter().map(|t| t / total).collect();
        let floors = match self.z_floor.len() {
            0 => vec![DEFAULT_Z_FLOOR; n],
            1 => vec![self.z_floor[0]; n],
            m if m == n => self.z_floor.clone(),
            m => {
                return Err(Error::config(
                    FILE,
                    "z_floor",
                    format!("{m} values for {n} observed signals (give none, one, or one per signal)"),
                ))
            }
        };
        Ok((weights, floors))
    }
}

fn check_tolerance(eps: f64) -> Result<()> {
    if !(eps > 0.0 && eps < 1.0) {
        return Err(Error::config(
            FILE,
            "tolerance",
            format!("ε = {eps} must lie in (0, 1)"),
        ));
    }
    Ok(())
}

fn check_h(h_s: f64) -> Result<()> {
    if !(h_s.is_finite() && h_s > 0.0) {
        return Err(Error::config(
            FILE,
            "h_s",
            format!("sampling interval {h_s} s must be finite and > 0"),
        ));
    }
    Ok(())
}

/// The T-test variant of Section 3.5 over `n` observed signals (see the module
/// docs). Pure: it sees only the samples pushed into it; allocation-free after
/// construction.
///
/// ```
/// use capsimo::simplify::steady::{SteadyParams, SteadyStateDetector};
/// // z = [fuel flow kg/s, speed m/s, wheel force N], sampled every h = 0.1 s.
/// let mut det = SteadyStateDetector::new(3, 0.1, &SteadyParams::default())?;
/// let mut fired_at = None;
/// for k in 0..1000 {
///     let t = k as f64 * 0.1;
///     let v = 20.0 * (1.0 - (-t / 2.0).exp()); // first-order approach to 20 m/s
///     if det.push(&[1e-3, v, 300.0]) {
///         fired_at = Some(t);
///         break;
///     }
/// }
/// assert!(fired_at.unwrap() > 10.0 && det.beta() <= 1e-3);
/// # Ok::<(), capsimo::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct SteadyStateDetector {
    n: usize,
    window: usize,
    tolerance: f64,
    h_s: f64,
    weights: Vec<f64>,
    floors: Vec<f64>,
    /// |Δz| per slot and signal, `ring[slot * n + j]`; NaN for a non-finite difference.
    ring: Vec<f64>,
    /// Σ of the finite |Δz| in the window, per signal.
    sum: Vec<f64>,
    /// Number of non-finite differences in the window, per signal.
    bad: Vec<usize>,
    /// Running max |z| since reset, per signal.
    z_max: Vec<f64>,
    last: Vec<f64>,
    /// Next ring slot to write.
    head: usize,
    /// Differences in the window (≤ window).
    filled: usize,
    samples: u64,
    beta: f64,
}

impl SteadyStateDetector {
    /// A detector for `n_signals` signals sampled every `h_s` seconds.
    pub fn new(n_signals: usize, h_s: f64, params: &SteadyParams) -> Result<Self> {
        check_h(h_s)?;
        let (weights, floors) = params.expand(n_signals)?;
        let n = n_signals;
        Ok(SteadyStateDetector {
            n,
            window: params.window,
            tolerance: params.tolerance,
            h_s,
            weights,
            floors,
            ring: vec![0.0; n * params.window],
            sum: vec![0.0; n],
            bad: vec![0; n],
            z_max: vec![0.0; n],
            last: vec![0.0; n],
            head: 0,
            filled: 0,
            samples: 0,
            beta: 1.0,
        })
    }

    /// Forgets all samples (a new grid point starts); keeps the allocations.
    pub fn reset(&mut self) {
        self.ring.fill(0.0);
        self.sum.fill(0.0);
        self.bad.fill(0);
        self.z_max.fill(0.0);
        self.last.fill(0.0);
        self.head = 0;
        self.filled = 0;
        self.samples = 0;
        self.beta = 1.0;
    }

    /// Feeds one sample (one value per signal, taken one interval `h` after the
    /// previous one) and returns whether the system is now steady (`β ≤ ε`
    /// over a full window). A sample of the wrong length is a caller bug: it is
    /// ignored (debug builds assert) and the answer is false.
    pub fn push(&mut self, z: &[f64]) -> bool {
        debug_assert_eq!(z.len(), self.n, "sample length");
        if z.len() != self.n {
            return false;
        }
        self.samples += 1;
        for (m, &x) in self.z_max.iter_mut().zip(z) {
            if x.abs() > *m {
                *m = x.abs();
            }
        }
        if self.samples == 1 {
            self.last.copy_from_slice(z);
            self.beta = 1.0;
            return false;
        }
        let full = self.filled == self.window;
        let base = self.head * self.n;
        for (j, &zj) in z.iter().enumerate() {
            let d = (zj - self.last[j]).abs();
            if full {
                let old = self.ring[base + j];
                if old.is_nan() {
                    self.bad[j] -= 1;
                } else {
                    self.sum[j] -= old;
                }
            }
            if d.is_finite() {
                self.sum[j] += d;
                self.ring[base + j] = d;
            } else {
                self.bad[j] += 1;
                self.ring[base + j] = f64::NAN;
            }
            self.last[j] = zj;
        }
        self.head += 1;
        if self.head == self.window {
            self.head = 0;
        }
        if !full {
            self.filled += 1;
        }
        if self.filled < self.window {
            self.beta = 1.0;
            return false;
        }
        if self.head == 0 {
            self.resum();
        }
        self.beta = self.combine();
        self.beta <= self.tolerance
    }

    /// Exact re-summation of the window (once per turnover, O(1) amortised).
    fn resum(&mut self) {
        for j in 0..self.n {
            let mut s = 0.0;
            for slot in 0..self.window {
                let d = self.ring[slot * self.n + j];
                if !d.is_nan() {
                    s += d;
                }
            }
            self.sum[j] = s;
        }
    }

    /// Dempster's rule (eq. 16), in the `ln_1p`/`exp_m1` form that keeps small β exact.
    fn combine(&self) -> f64 {
        let mut log_prod = 0.0;
        for j in 0..self.n {
            let w = self.weights[j];
            if w == 0.0 {
                continue;
            }
            let a = self.alpha_unclamped(j).min(1.0);
            log_prod += w * (-a).ln_1p();
        }
        -log_prod.exp_m1()
    }

    fn alpha_unclamped(&self, j: usize) -> f64 {
        if self.bad[j] > 0 {
            return 1.0;
        }
        let k = self.window as f64 * self.z_max[j].max(self.floors[j]);
        self.sum[j].max(0.0) / (self.h_s * k)
    }

    /// Steady-state index α_j of signal `j` in 1/s (NaN before the window is
    /// full or for `j` out of range). Not clamped.
    pub fn alpha(&self, j: usize) -> f64 {
        if j >= self.n || self.filled < self.window {
            return f64::NAN;
        }
        self.alpha_unclamped(j)
    }

    /// Combined index β after the last push (1 before the window is full).
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Whether the last push found the system steady.
    pub fn is_steady(&self) -> bool {
        self.filled == self.window && self.beta <= self.tolerance
    }

    /// z_j,max as used for normalisation (running max, at least the floor).
    pub fn z_max(&self, j: usize) -> f64 {
        match (self.z_max.get(j), self.floors.get(j)) {
            (Some(m), Some(f)) => m.max(*f),
            _ => f64::NAN,
        }
    }

    /// Samples pushed since the last reset.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Number of observed signals.
    pub fn n_signals(&self) -> usize {
        self.n
    }

    /// Window size N_w.
    pub fn window(&self) -> usize {
        self.window
    }
}

/// The naive test of eq. 17: steady when `|ż_j| / z_j,max ≤ ε` for every
/// signal, with `ż_j ≈ Δz_j / h` from the last two samples and z_j,max as in
/// [`SteadyStateDetector`] (running max since reset, floored). Kept for
/// comparison (paper Figure 4): it fires falsely at extrema of an oscillation.
#[derive(Debug, Clone)]
pub struct DerivativeTest {
    n: usize,
    tolerance: f64,
    h_s: f64,
    floors: Vec<f64>,
    z_max: Vec<f64>,
    last: Vec<f64>,
    samples: u64,
}

impl DerivativeTest {
    /// A test for `n_signals` signals sampled every `h_s` seconds; uses
    /// `params.tolerance` and `params.z_floor` (the window and θ do not apply).
    pub fn new(n_signals: usize, h_s: f64, params: &SteadyParams) -> Result<Self> {
        check_h(h_s)?;
        let (_, floors) = params.expand(n_signals)?;
        Ok(DerivativeTest {
            n: n_signals,
            tolerance: params.tolerance,
            h_s,
            floors,
            z_max: vec![0.0; n_signals],
            last: vec![0.0; n_signals],
            samples: 0,
        })
    }

    /// Forgets all samples.
    pub fn reset(&mut self) {
        self.z_max.fill(0.0);
        self.last.fill(0.0);
        self.samples = 0;
    }

    /// Feeds one sample; returns δ of eq. 17 (false on the first sample after a
    /// reset, for a non-finite value, or for a sample of the wrong length).
    pub fn push(&mut self, z: &[f64]) -> bool {
        debug_assert_eq!(z.len(), self.n, "sample length");
        if z.len() != self.n {
            return false;
        }
        self.samples += 1;
        let mut steady = self.samples > 1;
        for (j, &x) in z.iter().enumerate() {
            if x.abs() > self.z_max[j] {
                self.z_max[j] = x.abs();
            }
            let rate = (x - self.last[j]).abs() / self.h_s / self.z_max[j].max(self.floors[j]);
            // NaN (a non-finite sample) counts as not steady.
            if rate.is_nan() || rate > self.tolerance {
                steady = false;
            }
            self.last[j] = x;
        }
        steady
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> SteadyParams {
        SteadyParams::default()
    }

    /// Index of the first sample (0-based) at which the detector reports steady.
    fn first_steady(det: &mut SteadyStateDetector, h: f64, n: usize, z: impl Fn(f64) -> Vec<f64>) -> Option<usize> {
        (0..n).find(|&k| det.push(&z(k as f64 * h)))
    }

    #[test]
    fn params_validation_names_fields() {
        let mut p = params();
        assert!(p.validate().is_ok());
        p.window = 1;
        assert!(p.validate().unwrap_err().to_string().contains("window"));
        let mut p = params();
        p.tolerance = 1.0;
        assert!(p.validate().unwrap_err().to_string().contains("tolerance"));
        p.tolerance = 0.0;
        assert!(p.validate().is_err());
        p.tolerance = f64::NAN;
        assert!(p.validate().is_err());
        let mut p = params();
        p.significance = vec![1.0, -1.0];
        assert!(p.validate().unwrap_err().to_string().contains("significance"));
        p.significance = vec![0.0, 0.0];
        assert!(p.validate().is_err());
        p.significance = vec![1.0, 0.0];
        assert!(SteadyStateDetector::new(2, 0.1, &p).is_ok());
        assert!(SteadyStateDetector::new(3, 0.1, &p)
            .unwrap_err()
            .to_string()
            .contains("significance"));
        let mut p = params();
        p.z_floor = vec![0.0];
        assert!(p.validate().unwrap_err().to_string().contains("z_floor"));
        assert!(SteadyStateDetector::new(1, 0.0, &params()).is_err());
        assert!(SteadyStateDetector::new(0, 0.1, &params()).is_err());
        let t: SteadyParams =
            toml::from_str("window = 20\ntolerance = 1e-4\nsignificance = [1.0, 2.0, 0.5]\n").unwrap();
        assert_eq!(t.window, 20);
        assert!(toml::from_str::<SteadyParams>("windw = 20").is_err());
        let from_study = SteadyParams::from(&crate::study::SteadySettings::default());
        assert_eq!(from_study, SteadyParams::default());
    }

    #[test]
    fn constant_is_steady_after_one_full_window() {
        let mut det = SteadyStateDetector::new(3, 0.1, &params()).unwrap();
        for k in 0..10 {
            assert!(!det.push(&[5.0, -2.0, 1e-4]), "sample {k}");
            assert_eq!(det.beta(), 1.0);
        }
        // Sample 11 completes N_w = 10 differences.
        assert!(det.push(&[5.0, -2.0, 1e-4]));
        assert_eq!(det.beta(), 0.0);
        assert!(det.is_steady());
        det.reset();
        assert!(!det.is_steady());
        assert_eq!(det.samples(), 0);
        assert!(!det.push(&[5.0, -2.0, 1e-4]));
    }

    #[test]
    fn zero_signal_does_not_divide_by_zero() {
        let mut det = SteadyStateDetector::new(2, 0.1, &params()).unwrap();
        let mut steady = false;
        for _ in 0..11 {
            steady = det.push(&[0.0, 3.0]);
        }
        assert!(steady);
        assert_eq!(det.z_max(0), DEFAULT_Z_FLOOR);
        assert_eq!(det.alpha(0), 0.0);
    }

    /// First-order step z = 1 − e^{−t/τ}: a monotone signal, so over a full
    /// window Σ|Δz| = z(t) − z(t − N_w h) and z_max = z(t); the detector must
    /// fire at the first sample where that exact expression is ≤ ε.
    #[test]
    fn first_order_step_fires_when_the_analytic_index_drops_below_epsilon() {
        let (tau, h, nw, eps) = (2.0, 0.05, 10usize, 1e-3);
        let z = |t: f64| 1.0 - (-t / tau).exp();
        let mut det = SteadyStateDetector::new(1, h, &params()).unwrap();
        let k = first_steady(&mut det, h, 100_000, |t| vec![z(t)]).expect("must settle");
        let alpha = |k: usize| {
            let t = k as f64 * h;
            (z(t) - z(t - nw as f64 * h)) / (h * nw as f64 * z(t))
        };
        let predicted = (nw..100_000).find(|&k| alpha(k) <= eps).unwrap();
        assert_eq!(k, predicted);
        // Consistency with ε: the mean relative rate e^{−t/τ}/τ is ~ε there,
        // i.e. t ≈ τ·ln(1/(τ ε)) + half a window.
        let t = k as f64 * h;
        let t_expected = tau * (1.0 / (tau * eps)).ln() + 0.5 * nw as f64 * h;
        assert!((t - t_expected).abs() < 2.0 * h, "t = {t}, expected ≈ {t_expected}");
        // And it has settled: within τ·ε (one time constant's worth of ε) of the final value.
        assert!((1.0 - z(t)) < 1.1 * tau * eps);
        assert!(det.alpha(0) <= eps && det.alpha(0) > 0.9 * eps);
    }

    /// Under-damped step response; sampled so that a difference straddles the
    /// first peak symmetrically (the situation of the paper's Figure 4): the
    /// derivative there is ≈ 0, so eq. 17 fires although z is 37 % off; the
    /// T-test only fires once the oscillation has died out.
    #[test]
    fn underdamped_step_fools_the_derivative_test_but_not_the_t_test() {
        let zeta: f64 = 0.3;
        let h = 0.01;
        let t_peak = 100.5 * h; // peak midway between samples 100 and 101
        let wd = std::f64::consts::PI / t_peak;
        let wn = wd / (1.0 - zeta * zeta).sqrt();
        let sigma = zeta * wn;
        let z = |t: f64| 1.0 - (-sigma * t).exp() * ((wd * t).cos() + sigma / wd * (wd * t).sin());
        let n = 3000;
        let mut naive = DerivativeTest::new(1, h, &params()).unwrap();
        let k_naive = (0..n).find(|&k| naive.push(&[z(k as f64 * h)])).expect("eq. 17 fires");
        assert!((100..=101).contains(&k_naive), "eq. 17 fired at sample {k_naive}");
        let err_naive = (z(k_naive as f64 * h) - 1.0).abs();
        assert!(err_naive > 0.3, "eq. 17 fired at |z − 1| = {err_naive}");

        let mut det = SteadyStateDetector::new(1, h, &params()).unwrap();
        let mut betas = Vec::new();
        let k_t = (0..n)
            .find(|&k| {
                let s = det.push(&[z(k as f64 * h)]);
                betas.push(det.beta());
                s
            })
            .expect("T-test fires eventually");
        // Not at any of the extrema that carry a visible error: from its first
        // firing on, z stays within 1 % of its final value.
        let worst_after = (k_t..n).map(|k| (z(k as f64 * h) - 1.0).abs()).fold(0.0, f64::max);
        assert!(
            worst_after < 0.01,
            "T-test fired at sample {k_t} with later |z − 1| up to {worst_after}"
        );
        assert!(k_t > 3 * k_naive);
        // β near the first peak is far above ε.
        assert!(betas[100] > 10.0 * 1e-3, "β at the peak = {}", betas[100]);
    }

    #[test]
    fn ramp_is_never_steady() {
        let h = 0.1;
        let mut det = SteadyStateDetector::new(1, h, &params()).unwrap();
        // 600 s at 0.5 m/s² from 0: α = 1/t ≥ 1/600 > ε throughout.
        assert_eq!(first_steady(&mut det, h, 6000, |t| vec![0.5 * t]), None);
        assert!(det.alpha(0) > 1e-3);
        let mut naive = DerivativeTest::new(1, h, &params()).unwrap();
        assert!((0..6000).all(|k| !naive.push(&[0.5 * k as f64 * h])));
    }

    #[test]
    fn dempster_combination_and_significance_weights() {
        // Signal 0 constant; signal 1 a slow ramp with relative rate ~3e-3/s.
        let h = 0.1;
        let z = |t: f64| [10.0, 1.0 + 0.003 * t];
        let run = |theta: Vec<f64>| {
            let p = SteadyParams {
                significance: theta,
                ..params()
            };
            let mut det = SteadyStateDetector::new(2, h, &p).unwrap();
            let mut last = false;
            for k in 0..=40 {
                last = det.push(&z(k as f64 * h));
            }
            (last, det.beta(), det.alpha(0), det.alpha(1))
        };
        let (steady_eq, beta_eq, a0, a1) = run(vec![]);
        assert_eq!(a0, 0.0);
        assert!(a1 > 1e-3, "α_1 = {a1}");
        // Equal weights: β = 1 − (1 − α_1)^{1/2}.
        let want = 1.0 - (1.0 - a1).powf(0.5);
        assert!((beta_eq - want).abs() < 1e-15, "{beta_eq} vs {want}");
        // θ = (3, 1): exponent 1/4 halves β, which crosses ε here.
        let (steady_w, beta_w, _, _) = run(vec![3.0, 1.0]);
        assert!((beta_w - (1.0 - (1.0 - a1).powf(0.25))).abs() < 1e-15);
        assert!(
            beta_w < 1e-3 && beta_eq > 1e-3,
            "β = {beta_w} (weighted), {beta_eq} (equal)"
        );
        assert!(steady_w);
        // θ_1 = 0 ignores the moving signal entirely; θ_0 = 0 leaves only it.
        let (steady_ignore, beta_ignore, _, _) = run(vec![1.0, 0.0]);
        assert!(steady_ignore && beta_ignore == 0.0);
        let (steady_only, beta_only, _, _) = run(vec![0.0, 1.0]);
        assert!(!steady_only);
        assert!((beta_only - a1).abs() < 1e-15);
        assert!(!steady_eq);
        // A violent transient (α > 1) makes β exactly 1.
        let mut det = SteadyStateDetector::new(2, h, &params()).unwrap();
        for k in 0..11 {
            det.push(&[1.0, if k % 2 == 0 { 1.0 } else { -1.0 }]);
        }
        assert!(det.alpha(1) > 1.0);
        assert_eq!(det.beta(), 1.0);
    }

    #[test]
    fn non_finite_sample_blocks_until_it_leaves_the_window() {
        let mut det = SteadyStateDetector::new(1, 0.1, &params()).unwrap();
        for _ in 0..11 {
            det.push(&[1.0]);
        }
        assert!(det.is_steady());
        assert!(!det.push(&[f64::NAN]));
        // The NaN is in two differences (into it, and out of it with the next
        // clean sample k = 0); the window is clean again at k = N_w = 10.
        for k in 0..=10 {
            let s = det.push(&[1.0]);
            assert_eq!(s, k == 10, "sample {k} after the NaN");
        }
    }

    #[test]
    fn recursive_sum_matches_the_direct_sum_over_long_runs() {
        let h = 0.01;
        let mut det = SteadyStateDetector::new(1, h, &params()).unwrap();
        let z = |k: usize| (k as f64 * 0.37).sin() * 1e3 + (k as f64 * 0.011).cos();
        for k in 0..20_003 {
            det.push(&[z(k)]);
            if k >= 10 && k % 997 == 0 {
                let direct: f64 = (k - 9..=k).map(|i| (z(i) - z(i - 1)).abs()).sum();
                let zmax = (0..=k).map(|i| z(i).abs()).fold(0.0, f64::max);
                let want = direct / (h * 10.0 * zmax);
                assert!((det.alpha(0) - want).abs() <= 1e-12 * want, "k = {k}");
            }
        }
    }
}
