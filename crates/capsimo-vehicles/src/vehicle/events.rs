//! Discrete events between internal steps: the HEV's engine on/off, the shift schedule, the
//! launch device (clutch open/slip/lock, or the converter's lock-up) and fuel cut-off.

use super::state::X;
use super::{Disc, Electric, Launch, Vehicle};
use crate::components::clutch::CouplingMode;
use crate::components::engine::{EngineMode, RPM};
use crate::components::torque_converter::TorqueConverter;
use crate::tables::fclamp;

impl Vehicle {
    /// Discrete events: gear, launch device, engine on/off, fuel cut. Returns whether the
    /// discrete state changed.
    pub(super) fn events(&mut self) -> bool {
        let d_before = self.st.d;
        let mut d = self.st.d;
        let started = match &self.el {
            Some(el) => self.engine_on_off(el, &mut d),
            None => false,
        };
        if started {
            // a cranked engine starts from zero brake torque
            self.st.x.dy.engine_torque_nm = 0.0;
        }
        let target = self.gear_target(&d);
        let mut xs = self.st.x;
        if target != d.gearbox.gear {
            self.shift(&mut xs, &mut d, target);
        }
        match &self.launch {
            Launch::Clutch(c) => self.clutch_events(c.engage_s, &mut xs, &mut d),
            Launch::Converter(tc) => self.lockup_events(tc, &mut xs, &mut d),
            Launch::Ideal => self.ideal_events(&mut xs, &mut d),
        }
        self.fuel_cut_events(&xs, &mut d);
        self.st.x = xs;
        self.st.d = d;
        d != d_before
    }

    /// HEV engine on/off (ice_enable = 0 forces off, em_enable = 0 forces on); true when a
    /// cranked engine has just started.
    fn engine_on_off(&self, el: &Electric, d: &mut Disc) -> bool {
        let t = self.st.t;
        let inp = &self.st.inp;
        let o = &self.st.out;
        let v = self.st.x.dy.v_mps;
        let soc = self.st.x.dy.soc;
        let want = if !inp.ice_en {
            false
        } else if !inp.em_en {
            true
        } else if inp.split_en {
            o.f_dem - inp.split_f > 1.0 && v > 0.0
        } else {
            let w_in = o.w_in;
            let p_dem = o.f_dem * v;
            let soc_low = soc < el.battery.soc_min + if d.engine.mode == EngineMode::Run { 0.03 } else { 0.0 };
            let ev_ok = v < el.hev.ev_max_v
                && p_dem < el.hev.ev_max_p
                && !soc_low
                && o.t_in_req < 0.9 * el.machine.tables.max_torque_nm.eval(w_in.abs());
            if o.f_dem <= 0.0 || v < 0.3 {
                soc_low && v > 0.3 && o.f_dem > 0.0
            } else {
                !ev_ok
            }
        };
        let forced = !inp.ice_en || !inp.em_en;
        let dwell_ok = forced || t - d.engine.t_mode_change >= el.hev.min_state_s;
        match d.engine.mode {
            EngineMode::Off if want && dwell_ok => {
                d.engine.mode = EngineMode::Crank;
                d.engine.t_mode_change = t;
            }
            EngineMode::Crank | EngineMode::Run if !want && dwell_ok => {
                d.engine.mode = EngineMode::Off;
                d.engine.t_mode_change = t;
                d.coupling.mode = CouplingMode::Open;
            }
            EngineMode::Crank if self.st.x.dy.engine_rad_s >= 0.8 * self.engine.w_idle => {
                d.engine.mode = EngineMode::Run;
                return true;
            }
            _ => {}
        }
        false
    }

    /// The gear the schedule (or the gear request) wants.
    fn gear_target(&self, d: &Disc) -> usize {
        let t = self.st.t;
        let inp = &self.st.inp;
        let o = &self.st.out;
        let gb = &self.gearbox;
        let n = gb.n();
        let v = self.st.x.dy.v_mps;
        let gear = d.gearbox.gear;
        if inp.gear_req >= 0.5 {
            return (inp.gear_req.round() as usize).clamp(1, n);
        }
        if t - d.gearbox.t_last_shift < gb.min_shift_interval_s {
            return gear;
        }
        if v < 1.0 {
            return 1;
        }
        let manual = matches!(self.launch, Launch::Clutch(_));
        // The schedule's pedal is the driver's power demand over rated power, the same in
        // every gear. (The torque pedal rises after an upshift by the ratio step and then
        // called for the downshift back: the gearbox hunted 2-3-2-3 on NEDC accelerations.)
        let pedal = fclamp(o.f_dem * v / self.engine.p_rated_w, 0.0, 1.0);
        let (up, down) = gb.schedule(pedal);
        let w = v * gb.k(gear);
        // Coasting or braking, the driver does not go down into first: as R83 has it
        // for the NEDC, the car slows in second and the clutch opens near 10 km/h.
        let coasting_into_first = manual && gear == 2 && o.f_dem <= 0.0;
        // kick-down: the demand is beyond full load in this gear
        // (not near the top of the schedule: there the answer is the upshift)
        let kick = o.accel >= 0.99 && w < up;
        // and only into a gear whose full load still covers the demand (else the car
        // would be power-limited in it and kick down again)
        let next_covers = gear < n && {
            let gk = &gb.gears[gear];
            let w_next = v * gk.k;
            0.75 * self.engine.max_torque_nm.eval(w_next) * gk.ig * self.body.inv_r > o.f_dem
        };
        // (a gear already at full load shifts up anyway: the next one gives more power
        // at the rev limit; there is no gear above the top one, at full load or not)
        let saturated = o.accel >= 0.99;
        // a manual shift still synchronising (its pedal reads high) does not shift again
        let synchronising = manual && d.coupling.mode == CouplingMode::Slip;
        if w > up && gear < n && (next_covers || saturated) && !kick {
            gear + 1
        } else if (w < down || kick) && gear > 1 && !synchronising && !coasting_into_first {
            // never into a gear that would call for an upshift at once
            let w_lo = v * gb.k(gear - 1);
            if w_lo < 0.9 * self.engine.speed_max_rad_s && w_lo < 0.95 * up {
                gear - 1
            } else {
                gear
            }
        } else {
            gear
        }
    }

    /// Change gear. A clutch opens (the engine runs free and re-synchronises by slipping); a
    /// converter's lock-up opens and the engine follows the turbine (a power shift). The input
    /// shaft (with the machine or turbine) is synchronised to the new gear conserving momentum
    /// at the wheels; the kinetic-energy difference is a gearbox (synchroniser, shift-clutch) loss.
    pub(super) fn shift(&self, x: &mut X, d: &mut Disc, target: usize) {
        if d.coupling.mode == CouplingMode::Locked {
            d.coupling.mode = CouplingMode::Slip;
            d.coupling.last_slip = 0.0;
            d.engine.fuel_cut = false;
        }
        d.coupling.lockable_since = None;
        let ke_before = self.kinetic(x, d);
        let j_s = self.gearbox.j_shaft;
        let m_out = self.body.mass_kg + self.body.wheel_mass_kg;
        let w_old = x.dy.v_mps * self.gearbox.k(d.gearbox.gear);
        let k_new = self.gearbox.k(target);
        let v_new = (m_out * x.dy.v_mps + j_s * k_new * w_old) / (m_out + j_s * k_new * k_new);
        x.dy.v_mps = v_new;
        if matches!(self.launch, Launch::Converter(_) | Launch::Ideal) && w_old > 0.0 {
            // A power shift: the oncoming clutch takes the engine to the new ratio within the
            // shift (its inertia phase, here at once) at the converter's speed ratio, so the
            // engine's kinetic energy goes to the shift clutch, not through the converter as
            // a torque spike at the wheels.
            x.dy.engine_rad_s *= v_new * k_new / w_old;
        }
        d.gearbox.gear = target;
        d.gearbox.t_last_shift = self.st.t;
        if d.coupling.mode == CouplingMode::Slip {
            d.coupling.last_slip = x.dy.engine_rad_s - v_new * k_new;
        }
        let ke_after = self.kinetic(x, d);
        x.acc.loss_gearbox_j += ke_before - ke_after;
    }

    /// Lock engine and driveline together conserving momentum; the kinetic-energy difference
    /// is dissipated in the clutch (or lock-up clutch).
    fn lock(&self, x: &mut X, d: &mut Disc, k: f64) {
        let j_e = self.engine.inertia_kg_m2;
        let ke_before = {
            let m_eff = self.m_eff(d);
            0.5 * m_eff * x.dy.v_mps * x.dy.v_mps + 0.5 * j_e * x.dy.engine_rad_s * x.dy.engine_rad_s
        };
        let m_open = self.m_eff(d);
        let v_new = (m_open * x.dy.v_mps + j_e * k * x.dy.engine_rad_s.max(0.0)) / (m_open + j_e * k * k);
        d.coupling.mode = CouplingMode::Locked;
        d.coupling.lockable_since = None;
        x.dy.v_mps = v_new;
        x.dy.engine_rad_s = v_new * k;
        let ke_after = 0.5 * self.m_eff(d) * v_new * v_new;
        x.acc.loss_clutch_j += ke_before - ke_after;
    }

    /// The friction clutch: opens below idle or with the engine off, slips to launch and to
    /// synchronise, locks when the slip closes or the driver has it fully in.
    fn clutch_events(&self, engage_s: f64, x: &mut X, d: &mut Disc) {
        let t = self.st.t;
        let o = &self.st.out;
        let hev = self.el.is_some();
        let w_idle = self.engine.w_idle;
        let k = self.gearbox.k(d.gearbox.gear);
        let w_in = x.dy.v_mps * k;
        let running = d.engine.mode == EngineMode::Run;
        let engine_wanted_for_drive = if hev { running } else { o.f_dem > 0.0 };
        match d.coupling.mode {
            CouplingMode::Locked => {
                if !running || w_in < 0.9 * w_idle {
                    d.coupling.mode = CouplingMode::Open;
                    d.engine.fuel_cut = false;
                }
            }
            CouplingMode::Open => {
                if running && engine_wanted_for_drive && x.dy.v_mps > -0.5 {
                    d.coupling.mode = CouplingMode::Slip;
                    d.coupling.last_slip = x.dy.engine_rad_s - w_in;
                    d.coupling.lockable_since = None;
                }
            }
            CouplingMode::Slip => {
                let slip = x.dy.engine_rad_s - w_in;
                let crossed = slip * d.coupling.last_slip < 0.0;
                let lockable = w_in >= 0.9 * w_idle;
                // A driver lets the clutch in fully within `engage_s` of the moment it can
                // lock: the clutch then clamps and the slip closes at once.
                let engaged = lockable && d.coupling.lockable_since.is_some_and(|t0| t - t0 >= engage_s);
                d.coupling.lockable_since = if lockable {
                    Some(d.coupling.lockable_since.unwrap_or(t))
                } else {
                    None
                };
                if !running || (!hev && o.f_dem <= 0.0 && w_in < w_idle) {
                    d.coupling.mode = CouplingMode::Open;
                    d.coupling.lockable_since = None;
                } else if (slip.abs() < 3.0 || crossed || engaged) && lockable {
                    self.lock(x, d, k);
                } else {
                    d.coupling.last_slip = slip;
                }
            }
        }
    }

    /// The converter's lock-up clutch: closes from its lowest gear and turbine speed once the
    /// converter is near coupling (speed ratio ≥ 0.9), opens below 0.9 × that speed, in a
    /// lower gear, and at full accelerator (for torque multiplication).
    fn lockup_events(&self, tc: &TorqueConverter, x: &mut X, d: &mut Disc) {
        let o = &self.st.out;
        let k = self.gearbox.k(d.gearbox.gear);
        let w_in = x.dy.v_mps * k;
        let gear_ok = d.gearbox.gear >= tc.lockup_min_gear;
        match d.coupling.mode {
            CouplingMode::Locked => {
                if !gear_ok || w_in < 0.9 * tc.lockup_min_rad_s || o.accel >= 0.99 {
                    d.coupling.mode = CouplingMode::Slip;
                    d.coupling.last_slip = 0.0;
                    d.engine.fuel_cut = false;
                }
            }
            _ => {
                let slip = x.dy.engine_rad_s - w_in;
                let near_coupling = slip.abs() <= 0.1 * w_in;
                if gear_ok && w_in >= tc.lockup_min_rad_s && near_coupling && o.accel < 0.99 {
                    self.lock(x, d, k);
                } else {
                    d.coupling.mode = CouplingMode::Slip;
                    d.coupling.last_slip = slip;
                }
            }
        }
    }

    /// The ideal launch device: locks once the gearbox input reaches idle speed (the engine,
    /// held at idle, is then in step with it: the lock dissipates nothing but the governor's
    /// residual slip), unlocks below 0.9 × idle or with the engine off.
    fn ideal_events(&self, x: &mut X, d: &mut Disc) {
        let w_idle = self.engine.w_idle;
        let k = self.gearbox.k(d.gearbox.gear);
        let w_in = x.dy.v_mps * k;
        let running = d.engine.mode == EngineMode::Run;
        match d.coupling.mode {
            CouplingMode::Locked => {
                if !running || w_in < 0.9 * w_idle {
                    d.coupling.mode = CouplingMode::Slip;
                    d.coupling.last_slip = 0.0;
                    d.engine.fuel_cut = false;
                }
            }
            _ => {
                if running && w_in >= w_idle {
                    self.lock(x, d, k);
                } else {
                    d.coupling.mode = CouplingMode::Slip;
                    d.coupling.last_slip = x.dy.engine_rad_s - w_in;
                }
            }
        }
    }

    /// Fuel cut-off on overrun, with hysteresis on speed (only with the launch device locked,
    /// and only where the engine has it).
    fn fuel_cut_events(&self, x: &X, d: &mut Disc) {
        let inp = &self.st.inp;
        let o = &self.st.out;
        let hev = self.el.is_some();
        let running = d.engine.mode == EngineMode::Run;
        if !(d.coupling.mode == CouplingMode::Locked && running && self.engine.fuel_cut_off) {
            d.engine.fuel_cut = false;
            return;
        }
        let we = x.dy.engine_rad_s;
        let demand = if hev && inp.em_en {
            o.t_in_req
        } else {
            o.t_in_req + self.aux_w / we.max(1.0)
        };
        let min_cut = self.params.engine.fuel_cut_min_rpm * RPM;
        // Overrun above the cut-off speed. With the machine helping (HEV), any negative
        // demand goes to the machine and the engine closes its throttle. Engine alone, the
        // engine meets demands down to its closed-throttle torque with fuel on (Willans line
        // in the derivative), and the fuel is cut only when the demand is at or below it.
        let cut_at = if hev && inp.em_en {
            0.0
        } else {
            self.engine.closed_throttle(we)
        };
        if !d.engine.fuel_cut && demand <= cut_at && we > min_cut {
            d.engine.fuel_cut = true;
        } else if d.engine.fuel_cut && (demand > cut_at + 5.0 || we < 0.95 * min_cut) {
            d.engine.fuel_cut = false;
        }
    }
}
