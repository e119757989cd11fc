//! Integration of the vehicle's ODE over one communication step: fixed-step classical RK4
//! or adaptive Dormand–Prince 5(4) (first same as last), with the discrete events taken
//! between internal steps.

use super::state::{Acc, Dyn, NOMINAL, X};
use super::{Out, Vehicle};
use crate::components::clutch::CouplingMode;
use crate::components::driver::Driver;
use crate::params::SolverKind;
use capsimo::model::{ModelError, ModelResult};

/// Dormand–Prince 5(4) stage coefficients a_sj (row s: the stage s + 2).
const DP_A: [[f64; 6]; 6] = [
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];

/// Error coefficients (5th- minus 4th-order weights).
const DP_E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

impl Vehicle {
    /// The three later RK4 stages k2..k4 of a step of length h from the current state with
    /// the discrete state frozen. The state is read in place and updated in place by the
    /// caller (no copy of the 22-field state in and out of each step).
    #[inline(always)]
    fn rk4_stages(&self, h: f64, k1: &X) -> [X; 3] {
        let (x, d, inp, a) = (&self.st.x.dy, &self.st.d, &self.st.inp, self.st.a_ff);
        let mut k = [X::default(); 3];
        // the derivative reads only the controlled states: the quadratures need no stage values
        let y = x.plus_scaled(0.5 * h, &k1.dy);
        self.deriv::<false>(&y, d, inp, a, &mut k[0]);
        let y = x.plus_scaled(0.5 * h, &k[0].dy);
        self.deriv::<false>(&y, d, inp, a, &mut k[1]);
        let y = x.plus_scaled(h, &k[1].dy);
        self.deriv::<false>(&y, d, inp, a, &mut k[2]);
        k
    }

    /// One attempted Dormand–Prince 5(4) step; returns the error norm (≤ 1 accepted), the new
    /// state in `out`, and the last stage (f at the new state) in `k7`/`o7`.
    fn dopri(&self, x: &X, h: f64, k1: &X, out: &mut X, k7: &mut X, o7: &mut Out) -> f64 {
        let d = self.st.d;
        let inp = self.st.inp;
        let a = self.st.a_ff;
        let mut k = [X::default(); 7];
        k[0] = *k1;
        let mut y = *x;
        for s in 0..6 {
            let c = &DP_A[s][..=s];
            let (done, rest) = k.split_at_mut(s + 1);
            let kd: [&Dyn; 6] = std::array::from_fn(|j| &done[j.min(s)].dy);
            y.dy = x.dy.plus_combination(h, c, &kd[..=s]);
            if s == 5 {
                // the last stage is f at the new state: the quadratures are needed there
                let ka: [&Acc; 6] = std::array::from_fn(|j| &done[j.min(s)].acc);
                y.acc = x.acc.plus_combination(h, c, &ka[..=s]);
                *o7 = self.deriv::<true>(&y.dy, &d, &inp, a, &mut rest[0]);
            } else {
                self.deriv::<false>(&y.dy, &d, &inp, a, &mut rest[0]);
            }
        }
        *out = y;
        *k7 = k[6];
        let sp = &self.params.solver;
        let kd: [&Dyn; 7] = std::array::from_fn(|j| &k[j].dy);
        let e = Dyn::combination(&DP_E, &kd);
        let mut err: f64 = 0.0;
        let fields = [
            (e.v_mps, NOMINAL.v_mps, x.dy.v_mps, y.dy.v_mps),
            (
                e.engine_rad_s,
                NOMINAL.engine_rad_s,
                x.dy.engine_rad_s,
                y.dy.engine_rad_s,
            ),
            (
                e.engine_torque_nm,
                NOMINAL.engine_torque_nm,
                x.dy.engine_torque_nm,
                y.dy.engine_torque_nm,
            ),
            (
                e.driver_integral_n,
                NOMINAL.driver_integral_n,
                x.dy.driver_integral_n,
                y.dy.driver_integral_n,
            ),
            (e.soc, NOMINAL.soc, x.dy.soc, y.dy.soc),
        ];
        for (ei, nominal, xi, yi) in fields {
            let sc = sp.atol * nominal + sp.rtol * xi.abs().max(yi.abs());
            err = err.max((h * ei / sc).abs());
        }
        err
    }

    fn after_substep(&mut self) {
        let d = self.st.d;
        let x = &mut self.st.x;
        if d.coupling.mode == CouplingMode::Locked {
            x.dy.engine_rad_s = x.dy.v_mps * self.gearbox.ratios[d.gearbox.gear - 1] / self.body.wheel_radius_m;
        }
        if x.dy.engine_rad_s < 0.0 {
            x.dy.engine_rad_s = 0.0;
        }
    }

    /// Recompute the per-step caches (battery pack at the current soc, road-load estimate).
    fn refresh_caches(&mut self) {
        if let Some(el) = &self.el {
            self.st.pack = el.battery.pack(self.st.x.dy.soc);
        }
        let inp = self.st.inp;
        self.st.f_est = Driver::road_load_estimate(
            &self.params.body,
            self.body.mass_kg,
            inp.speed_ref,
            inp.sin_a,
            inp.cos_a,
        );
    }

    pub(super) fn refresh_out(&mut self) {
        self.refresh_caches();
        let x = self.st.x;
        let d = self.st.d;
        let inp = self.st.inp;
        let mut dx = X::default();
        self.st.out = self.deriv::<true>(&x.dy, &d, &inp, self.st.a_ff, &mut dx);
    }

    /// Advance by one communication step `dt` [s].
    pub(super) fn do_step(&mut self, dt: f64) -> ModelResult<()> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ModelError::new(format!("step size {dt} s must be finite and > 0")));
        }
        self.st.a_ff = self.driver.feedforward(self.st.inp.speed_ref, self.st.v_ref_prev, dt);
        self.st.v_ref_prev = self.st.inp.speed_ref;
        let t_end = self.st.t + dt;
        self.refresh_caches();
        let solver = self.params.solver.clone();
        let mut guard = 0usize;
        // k1 = f(x) at the current state; it also gives the outputs the events read. DOPRI's
        // last stage is f at the new state (FSAL) and is reused as the next k1.
        let mut k1 = X::default();
        let mut have_k1 = false;
        while self.st.t < t_end - 1e-12 {
            guard += 1;
            if guard > 10_000_000 {
                return Err(ModelError::new(format!("solver stalled at t = {} s", self.st.t)));
            }
            if let Some(el) = &self.el {
                self.st.pack = el.battery.pack(self.st.x.dy.soc);
            }
            if !have_k1 {
                self.st.out = self.deriv::<true>(&self.st.x.dy, &self.st.d, &self.st.inp, self.st.a_ff, &mut k1);
            }
            if self.events() {
                self.st.out = self.deriv::<true>(&self.st.x.dy, &self.st.d, &self.st.inp, self.st.a_ff, &mut k1);
            }
            have_k1 = false;
            let rem = t_end - self.st.t;
            match solver.method {
                SolverKind::Rk4 => {
                    let n = (rem / solver.step_s - 1e-9).ceil().max(1.0);
                    let h = rem / n;
                    let [k2, k3, k4] = self.rk4_stages(h, &k1);
                    self.st.x.rk4_update(h, &k1, &k2, &k3, &k4);
                    self.st.t += h;
                }
                SolverKind::Dopri => {
                    let mut h = self.st.h.min(solver.max_step_s).min(rem);
                    let mut y = X::default();
                    let mut k7 = X::default();
                    let mut o7 = Out::default();
                    let mut tries = 0;
                    loop {
                        let err = self.dopri(&self.st.x, h, &k1, &mut y, &mut k7, &mut o7);
                        tries += 1;
                        if err <= 1.0 || h <= 1e-6 || tries > 50 {
                            let fac = if err > 0.0 { 0.9 * err.powf(-0.2) } else { 5.0 };
                            self.st.h = (h * fac.clamp(0.2, 5.0)).min(solver.max_step_s).max(1e-6);
                            break;
                        }
                        h *= (0.9 * err.powf(-0.25)).clamp(0.1, 0.5);
                    }
                    self.st.x = y;
                    self.st.t += h;
                    // FSAL, unless the state is adjusted below (locked engine speed re-tied)
                    if self.st.d.coupling.mode != CouplingMode::Locked && self.st.x.dy.engine_rad_s >= 0.0 {
                        k1 = k7;
                        self.st.out = o7;
                        have_k1 = true;
                    }
                }
            }
            self.after_substep();
            // v·0 is NaN exactly for a non-finite v: one sum instead of a test per state
            if self.st.x.nan_probe().is_nan() {
                return Err(ModelError::new(format!("non-finite state at t = {} s", self.st.t)));
            }
        }
        self.st.t = t_end;
        self.refresh_out();
        Ok(())
    }
}
