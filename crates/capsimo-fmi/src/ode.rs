//! The integrators capsimo runs Model Exchange FMUs with: classical RK4 at a
//! fixed step and Dormand–Prince 5(4) with step-size control and its
//! continuous extension of order 4 (Hairer, Nørsett & Wanner, *Solving ODEs
//! I*, II.6), plus the location of zero crossings of event indicators on the
//! dense output.
//!
//! Why not an ODE crate: the right-hand side here is an FMU, whose every
//! evaluation is a fallible, state-changing C call (fmiXSetTime,
//! fmiXSetContinuousStates, fmiXGetDerivatives), where a Discard must reject
//! the trial step and an Error must stop with the FMU's message; the kept
//! crates (`ode_solvers`, `differential-equations`) take an infallible
//! `fn diff(&self, t, y, dydt)`, and event handling needs the FMU's own event
//! indicators evaluated through the same calls, plus a hook after every
//! accepted step (fmiXCompletedIntegratorStep) that may end the integration.

/// The system being integrated: an FMU in Continuous-Time Mode.
pub trait System {
    type Error;
    /// dx/dt at (t, x). `Ok(false)` means the FMU discarded the point (the
    /// trial step is rejected and retried smaller).
    fn derivatives(&mut self, t: f64, x: &[f64], dx: &mut [f64]) -> Result<bool, Self::Error>;
    /// The event indicators at (t, x).
    fn indicators(&mut self, t: f64, x: &[f64], z: &mut [f64]) -> Result<(), Self::Error>;
    /// Called once after each accepted step, with the system at its end:
    /// `Ok(true)` when the FMU asks for an event there (a step event).
    fn step_completed(&mut self, t: f64, x: &[f64]) -> Result<bool, Self::Error>;
    /// The error for a step that the FMU kept discarding down to the smallest step.
    fn discarded(&mut self, t: f64, x: &[f64]) -> Self::Error;
}

/// How the states are integrated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Classical RK4 with steps of at most `step_s` (each interval is cut
    /// into equal steps that land on its end).
    Rk4 { step_s: f64 },
    /// Dormand–Prince 5(4): error per step within `rtol·|x| + atol_i` (atol_i
    /// = rtol · nominal_i, as FMPy sets CVode), steps of at most `max_step_s`.
    Dopri5 { rtol: f64, max_step_s: f64 },
}

/// Why an integration call returned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stop {
    /// The end time was reached.
    Reached,
    /// Event indicator(s) crossed zero; the state is at the crossing, located
    /// to [`root_tolerance`] in time (the end of the bracket after the crossing).
    StateEvent,
    /// The FMU asked for an event after an accepted step.
    StepEvent,
}

/// Time tolerance of the root location at time `t` with step `h`: the same
/// as SUNDIALS CVODE's (100 · unit round-off · (|t| + |h|)), so that events
/// are located as tightly as FMPy's solver locates them.
pub fn root_tolerance(t: f64, h: f64) -> f64 {
    100.0 * f64::EPSILON * (t.abs() + h.abs())
}

/// A zero crossing of indicator values from `a` to `b`, as FMPy detects it
/// (a sign change, or a move from non-zero onto zero).
pub fn crossed(a: f64, b: f64) -> bool {
    (a < 0.0 && b >= 0.0) || (a > 0.0 && b <= 0.0)
}

// Dormand–Prince 5(4) tableau.
const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
// b − b̂ (the embedded 4th-order error estimate).
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
// Continuous extension (order 4).
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// The smallest step relative to the time before a Discard becomes an error.
const MIN_STEP_REL: f64 = 1e-13;

/// Integrator state and scratch, sized for `n` states and `m` indicators.
#[derive(Debug, Clone)]
pub struct Integrator {
    pub method: Method,
    n: usize,
    k: [Vec<f64>; 7],
    xs: Vec<f64>,
    x1: Vec<f64>,
    /// Dense-output coefficients of the last accepted step (5 vectors).
    r: [Vec<f64>; 5],
    /// Start and length of the last accepted step.
    t_last: f64,
    h_last: f64,
    /// The next step size to try (adaptive).
    h_next: f64,
    /// For RK4's cubic Hermite dense output.
    f1: Vec<f64>,
    z0: Vec<f64>,
    z1: Vec<f64>,
    zm: Vec<f64>,
    xm: Vec<f64>,
    /// Absolute tolerances (rtol · nominal).
    atol: Vec<f64>,
    /// Accepted and rejected steps, RHS evaluations so far.
    pub accepted: u64,
    pub rejected: u64,
    pub evaluations: u64,
}

impl Integrator {
    pub fn new(method: Method, n: usize, m: usize) -> Self {
        let v = || vec![0.0; n];
        Integrator {
            method,
            n,
            k: [v(), v(), v(), v(), v(), v(), v()],
            xs: v(),
            x1: v(),
            r: [v(), v(), v(), v(), v()],
            t_last: 0.0,
            h_last: 0.0,
            h_next: 0.0,
            f1: v(),
            z0: vec![0.0; m],
            z1: vec![0.0; m],
            zm: vec![0.0; m],
            xm: v(),
            atol: vec![0.0; n],
            accepted: 0,
            rejected: 0,
            evaluations: 0,
        }
    }

    /// Set the absolute tolerances from the states' nominal values.
    pub fn set_nominals(&mut self, nominals: &[f64]) {
        let rtol = match self.method {
            Method::Dopri5 { rtol, .. } => rtol,
            Method::Rk4 { .. } => 0.0,
        };
        for (a, n) in self.atol.iter_mut().zip(nominals) {
            *a = rtol * n.abs().max(f64::MIN_POSITIVE);
        }
    }

    /// Forget the step-size history (after an event the solution restarts).
    pub fn restart(&mut self) {
        self.h_next = 0.0;
    }

    /// The next step size to try (0: chosen afresh), for saved states.
    pub fn step_hint(&self) -> f64 {
        self.h_next
    }

    /// Continue with the step size of a saved state.
    pub fn set_step_hint(&mut self, h: f64) {
        self.h_next = h;
    }

    /// Integrate `x` from `*t` to `t_end` (or to the first event): on return
    /// `*t` and `x` are where the integration stopped, and the system was
    /// last evaluated there (derivatives or indicators at the final point).
    /// `z` holds the indicators at the start and gets those at the end.
    pub fn integrate<S: System>(
        &mut self,
        sys: &mut S,
        t: &mut f64,
        t_end: f64,
        x: &mut [f64],
        z: &mut [f64],
    ) -> Result<Stop, S::Error> {
        debug_assert_eq!(x.len(), self.n);
        if self.n == 0 {
            // No states: only indicators and the step hook at the end.
            let t0 = *t;
            self.z0.copy_from_slice(z);
            sys.indicators(t_end, x, z)?;
            if self.z0.iter().zip(z.iter()).any(|(a, b)| crossed(*a, *b)) {
                let stop = self.locate_without_states(sys, t0, t_end, x, z)?;
                *t = stop;
                return Ok(Stop::StateEvent);
            }
            *t = t_end;
            return Ok(if sys.step_completed(t_end, x)? {
                Stop::StepEvent
            } else {
                Stop::Reached
            });
        }
        loop {
            let remaining = t_end - *t;
            if remaining <= root_tolerance(*t, remaining) {
                *t = t_end;
                return Ok(Stop::Reached);
            }
            let accepted = match self.method {
                Method::Rk4 { step_s } => {
                    let steps = (remaining / step_s).ceil().max(1.0);
                    // Equal steps to t_end: the first of them now.
                    let h = if steps <= 1.0 { remaining } else { remaining / steps };
                    self.rk4_step(sys, *t, h, x)?
                }
                Method::Dopri5 { rtol, max_step_s } => self.dopri_step(sys, *t, t_end, rtol, max_step_s, x)?,
            };
            let (t0, h) = accepted;
            let t1 = if t0 + h >= t_end - root_tolerance(t_end, h) {
                t_end
            } else {
                t0 + h
            };
            self.z0.copy_from_slice(z);
            sys.indicators(t1, &self.x1, &mut self.z1)?;
            if self.z0.iter().zip(&self.z1).any(|(a, b)| crossed(*a, *b)) {
                let tr = self.locate(sys, t0, t1)?;
                *t = tr;
                x.copy_from_slice(&self.xm);
                z.copy_from_slice(&self.zm);
                return Ok(Stop::StateEvent);
            }
            *t = t1;
            x.copy_from_slice(&self.x1);
            z.copy_from_slice(&self.z1);
            if sys.step_completed(t1, x)? {
                return Ok(Stop::StepEvent);
            }
            if t1 >= t_end {
                return Ok(Stop::Reached);
            }
        }
    }

    /// One RK4 step of size `h` from (t, x); the result in `x1`, its dense output in `r`.
    #[allow(clippy::needless_range_loop)] // the states index several arrays at once (x, k, atol, r)
    fn rk4_step<S: System>(&mut self, sys: &mut S, t: f64, h: f64, x: &[f64]) -> Result<(f64, f64), S::Error> {
        let n = self.n;
        let [k1, k2, k3, k4, ..] = &mut self.k;
        if !sys.derivatives(t, x, k1)? {
            return Err(sys.discarded(t, x));
        }
        for i in 0..n {
            self.xs[i] = x[i] + 0.5 * h * k1[i];
        }
        if !sys.derivatives(t + 0.5 * h, &self.xs, k2)? {
            return Err(sys.discarded(t + 0.5 * h, &self.xs));
        }
        for i in 0..n {
            self.xs[i] = x[i] + 0.5 * h * k2[i];
        }
        if !sys.derivatives(t + 0.5 * h, &self.xs, k3)? {
            return Err(sys.discarded(t + 0.5 * h, &self.xs));
        }
        for i in 0..n {
            self.xs[i] = x[i] + h * k3[i];
        }
        if !sys.derivatives(t + h, &self.xs, k4)? {
            return Err(sys.discarded(t + h, &self.xs));
        }
        for i in 0..n {
            self.x1[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        // Cubic Hermite dense output from (x, f(x)) and (x1, f(x1)).
        if !sys.derivatives(t + h, &self.x1, &mut self.f1)? {
            return Err(sys.discarded(t + h, &self.x1));
        }
        self.evaluations += 5;
        for i in 0..n {
            let d = self.x1[i] - x[i];
            self.r[0][i] = x[i];
            self.r[1][i] = d;
            self.r[2][i] = h * self.k[0][i] - d;
            self.r[3][i] = d - h * self.f1[i] - self.r[2][i];
            self.r[4][i] = 0.0;
        }
        self.t_last = t;
        self.h_last = h;
        self.accepted += 1;
        Ok((t, h))
    }

    /// One accepted Dormand–Prince step from (t, x) towards `t_end`
    /// (retrying smaller after a rejection or a Discard).
    fn dopri_step<S: System>(
        &mut self,
        sys: &mut S,
        t: f64,
        t_end: f64,
        rtol: f64,
        max_step_s: f64,
        x: &[f64],
    ) -> Result<(f64, f64), S::Error> {
        let n = self.n;
        // Inputs may have changed since the last call: k1 afresh (no FSAL across calls).
        if !sys.derivatives(t, x, &mut self.k[0])? {
            return Err(sys.discarded(t, x));
        }
        self.evaluations += 1;
        let span = t_end - t;
        let mut h = if self.h_next > 0.0 {
            self.h_next
        } else {
            self.initial_step(span, rtol, x)
        };
        h = h.min(max_step_s).min(span);
        loop {
            if h < MIN_STEP_REL * t.abs().max(1.0) {
                return Err(sys.discarded(t, x));
            }
            let last = h >= span - root_tolerance(t_end, h);
            let h_try = if last { span } else { h };
            match self.dopri_trial(sys, t, h_try, x)? {
                None => {
                    // Discarded by the FMU: a quarter of the step.
                    self.rejected += 1;
                    h = 0.25 * h_try;
                }
                Some(err) => {
                    let fac = if err == 0.0 {
                        5.0
                    } else {
                        (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
                    };
                    if err <= 1.0 {
                        self.accepted += 1;
                        self.h_next = (h_try * fac).min(max_step_s);
                        // Dense output coefficients.
                        let [k1, _k2, k3, k4, k5, k6, k7] = &self.k;
                        for i in 0..n {
                            let d = self.x1[i] - x[i];
                            let bspl = h_try * k1[i] - d;
                            self.r[0][i] = x[i];
                            self.r[1][i] = d;
                            self.r[2][i] = bspl;
                            self.r[3][i] = d - h_try * k7[i] - bspl;
                            self.r[4][i] =
                                h_try * (D1 * k1[i] + D3 * k3[i] + D4 * k4[i] + D5 * k5[i] + D6 * k6[i] + D7 * k7[i]);
                        }
                        self.t_last = t;
                        self.h_last = h_try;
                        return Ok((t, h_try));
                    }
                    self.rejected += 1;
                    h = h_try * fac.min(1.0);
                }
            }
        }
    }

    /// Hairer's starting step: h with h·|f| ~ 1 % of the scale, and bounded by the span.
    #[allow(clippy::needless_range_loop)] // the states index several arrays at once (x, k, atol, r)
    fn initial_step(&self, span: f64, rtol: f64, x: &[f64]) -> f64 {
        let n = self.n as f64;
        let (mut d0, mut d1) = (0.0, 0.0);
        for i in 0..self.n {
            let sc = self.atol[i] + rtol * x[i].abs();
            let sc = if sc > 0.0 { sc } else { 1e-12 };
            d0 += (x[i] / sc).powi(2);
            d1 += (self.k[0][i] / sc).powi(2);
        }
        let (d0, d1) = ((d0 / n).sqrt(), (d1 / n).sqrt());
        let h = if d0 < 1e-5 || d1 < 1e-5 { 1e-6 } else { 0.01 * d0 / d1 };
        h.min(span).max(span * 1e-10)
    }

    /// One trial step: `None` if the FMU discarded a stage, else the error norm (x1, k7 filled).
    #[allow(clippy::needless_range_loop)] // the states index several arrays at once (x, k, atol, r)
    fn dopri_trial<S: System>(&mut self, sys: &mut S, t: f64, h: f64, x: &[f64]) -> Result<Option<f64>, S::Error> {
        let n = self.n;
        macro_rules! stage {
            ($out:expr, $c:expr, $($a:expr => $k:expr),+) => {{
                for i in 0..n {
                    self.xs[i] = x[i] + h * (0.0 $(+ $a * self.k[$k][i])+);
                }
                let mut kk = std::mem::take(&mut self.k[$out]);
                let ok = sys.derivatives(t + $c * h, &self.xs, &mut kk)?;
                self.k[$out] = kk;
                self.evaluations += 1;
                if !ok {
                    return Ok(None);
                }
            }};
        }
        stage!(1, C2, A21 => 0);
        stage!(2, C3, A31 => 0, A32 => 1);
        stage!(3, C4, A41 => 0, A42 => 1, A43 => 2);
        stage!(4, C5, A51 => 0, A52 => 1, A53 => 2, A54 => 3);
        stage!(5, 1.0, A61 => 0, A62 => 1, A63 => 2, A64 => 3, A65 => 4);
        for i in 0..n {
            self.x1[i] = x[i]
                + h * (A71 * self.k[0][i]
                    + A73 * self.k[2][i]
                    + A74 * self.k[3][i]
                    + A75 * self.k[4][i]
                    + A76 * self.k[5][i]);
        }
        let mut k7 = std::mem::take(&mut self.k[6]);
        let ok = sys.derivatives(t + h, &self.x1, &mut k7)?;
        self.k[6] = k7;
        self.evaluations += 1;
        if !ok {
            return Ok(None);
        }
        let rtol = match self.method {
            Method::Dopri5 { rtol, .. } => rtol,
            Method::Rk4 { .. } => 0.0,
        };
        let mut sum = 0.0;
        for i in 0..n {
            let e = h
                * (E1 * self.k[0][i]
                    + E3 * self.k[2][i]
                    + E4 * self.k[3][i]
                    + E5 * self.k[4][i]
                    + E6 * self.k[5][i]
                    + E7 * self.k[6][i]);
            let sc = self.atol[i] + rtol * x[i].abs().max(self.x1[i].abs());
            let sc = if sc > 0.0 { sc } else { f64::MIN_POSITIVE };
            sum += (e / sc).powi(2);
        }
        let err = (sum / n as f64).sqrt();
        Ok(Some(if err.is_finite() { err } else { f64::INFINITY }))
    }

    /// The state of the last accepted step at time `t` (dense output) into `out`.
    fn dense(&self, t: f64, out: &mut [f64]) {
        let s = ((t - self.t_last) / self.h_last).clamp(0.0, 1.0);
        let s1 = 1.0 - s;
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.r[0][i] + s * (self.r[1][i] + s1 * (self.r[2][i] + s * (self.r[3][i] + s1 * self.r[4][i])));
        }
    }

    /// Locate the first crossing in (t0, t1] on the dense output of the last
    /// step (Illinois-modified secant on the earliest crossing, bracket kept);
    /// leaves the state and indicators at the crossing in `xm`, `zm`.
    fn locate<S: System>(&mut self, sys: &mut S, t0: f64, t1: f64) -> Result<f64, S::Error> {
        let (mut ta, mut tb) = (t0, t1);
        let mut za = self.z0.clone();
        let mut zb = self.z1.clone();
        let mut xb = self.x1.clone();
        let tol = root_tolerance(t1, t1 - t0);
        let mut side = 0i8;
        let mut weight_a = 1.0;
        let mut weight_b = 1.0;
        for _ in 0..200 {
            if tb - ta <= tol {
                break;
            }
            // Secant estimate of the earliest crossing among the crossing indicators.
            let mut tm = tb;
            for (a, b) in za.iter().zip(&zb) {
                if crossed(*a, *b) {
                    let (wa, wb) = (a * weight_a, b * weight_b);
                    let est = if wb == wa {
                        0.5 * (ta + tb)
                    } else {
                        tb - wb * (tb - ta) / (wb - wa)
                    };
                    tm = tm.min(est);
                }
            }
            let half = 0.5 * tol;
            tm = tm.clamp(ta + half, tb - half);
            if !(tm > ta && tm < tb) {
                tm = 0.5 * (ta + tb);
            }
            let mut xm = std::mem::take(&mut self.xm);
            self.dense(tm, &mut xm);
            sys.indicators(tm, &xm, &mut self.zm)?;
            self.xm = xm;
            if za.iter().zip(&self.zm).any(|(a, m)| crossed(*a, *m)) {
                tb = tm;
                zb.copy_from_slice(&self.zm);
                xb.copy_from_slice(&self.xm);
                weight_b = 1.0;
                if side == -1 {
                    weight_a *= 0.5;
                }
                side = -1;
            } else {
                ta = tm;
                za.copy_from_slice(&self.zm);
                weight_a = 1.0;
                if side == 1 {
                    weight_b *= 0.5;
                }
                side = 1;
            }
        }
        self.xm.copy_from_slice(&xb);
        // The system was last evaluated at another point: leave it at the crossing.
        sys.indicators(tb, &xb, &mut self.zm)?;
        Ok(tb)
    }

    /// Without states the indicators depend on time alone: bisect on time.
    fn locate_without_states<S: System>(
        &mut self,
        sys: &mut S,
        t0: f64,
        t1: f64,
        x: &[f64],
        z: &mut [f64],
    ) -> Result<f64, S::Error> {
        let (mut ta, mut tb) = (t0, t1);
        let za = self.z0.clone();
        let tol = root_tolerance(t1, t1 - t0);
        let mut zm = vec![0.0; z.len()];
        while tb - ta > tol {
            let tm = 0.5 * (ta + tb);
            sys.indicators(tm, x, &mut zm)?;
            if za.iter().zip(&zm).any(|(a, m)| crossed(*a, *m)) {
                tb = tm;
            } else {
                ta = tm;
            }
        }
        sys.indicators(tb, x, z)?;
        Ok(tb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// x'' = −x as (x, v), an indicator on x, no discards.
    struct Osc {
        calls: usize,
    }

    impl System for Osc {
        type Error = String;
        fn derivatives(&mut self, _t: f64, x: &[f64], dx: &mut [f64]) -> Result<bool, String> {
            self.calls += 1;
            dx[0] = x[1];
            dx[1] = -x[0];
            Ok(true)
        }
        fn indicators(&mut self, _t: f64, x: &[f64], z: &mut [f64]) -> Result<(), String> {
            z[0] = x[0];
            Ok(())
        }
        fn step_completed(&mut self, _t: f64, _x: &[f64]) -> Result<bool, String> {
            Ok(false)
        }
        fn discarded(&mut self, t: f64, _x: &[f64]) -> String {
            format!("discarded at {t}")
        }
    }

    fn run(method: Method, t_end: f64) -> (f64, Vec<f64>, Stop) {
        let mut it = Integrator::new(method, 2, 1);
        it.set_nominals(&[1.0, 1.0]);
        let mut sys = Osc { calls: 0 };
        let (mut t, mut x, mut z) = (0.0, vec![1.0, 0.0], vec![1.0]);
        let stop = it.integrate(&mut sys, &mut t, t_end, &mut x, &mut z).unwrap();
        (t, x, stop)
    }

    #[test]
    fn dopri5_meets_its_tolerance_on_the_harmonic_oscillator() {
        for rtol in [1e-6, 1e-9] {
            let (t, x, stop) = run(Method::Dopri5 { rtol, max_step_s: 1.0 }, 1.4);
            assert_eq!((t, stop), (1.4, Stop::Reached));
            let err = (x[0] - 1.4f64.cos()).abs().max((x[1] + 1.4f64.sin()).abs());
            assert!(err < 20.0 * rtol, "rtol {rtol}: error {err}");
        }
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let err = |h: f64| {
            let (_, x, _) = run(Method::Rk4 { step_s: h }, 1.4);
            (x[0] - 1.4f64.cos()).abs()
        };
        let (e1, e2) = (err(0.1), err(0.05));
        let order = (e1 / e2).log2();
        assert!((order - 4.0).abs() < 0.3, "order {order} ({e1:e}, {e2:e})");
    }

    #[test]
    fn the_zero_crossing_is_located_to_the_root_tolerance() {
        // cos t crosses zero at π/2.
        for method in [
            Method::Dopri5 {
                rtol: 1e-10,
                max_step_s: 0.5,
            },
            Method::Rk4 { step_s: 0.01 },
        ] {
            let (t, x, stop) = run(method, 3.0);
            assert_eq!(stop, Stop::StateEvent, "{method:?}");
            let pi2 = std::f64::consts::FRAC_PI_2;
            // The time of the crossing of the numerical solution: within the
            // solver error of π/2, and x on the far side of zero (or at it).
            let tol = match method {
                Method::Dopri5 { .. } => 1e-9,
                Method::Rk4 { .. } => 1e-8,
            };
            assert!((t - pi2).abs() < tol, "{method:?}: t = {t}");
            assert!(x[0] <= 0.0 && x[0] > -1e-8, "{method:?}: x = {}", x[0]);
        }
    }
}
