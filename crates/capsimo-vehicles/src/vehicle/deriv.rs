//! The right-hand side of the vehicle's ODE, one function per stage of the power flow:
//! what the driver asks for, what engine and machine can give, how the launch device splits
//! it, the electric path, the wheels, and the state derivatives. It reads only the states
//! under error control (`Dyn`); the quadratures (`Acc`) are integrated beside them.

use super::state::{Acc, Dyn, X};
use super::{Disc, Electric, Inputs, Launch, Out, Vehicle, K_GOV};
use crate::components::battery::Pack;
use crate::components::body::RoadLoad;
use crate::components::clutch::{ClutchParams, CouplingMode, SLIP_FULL};
use crate::components::driver::{Demand, DriverState};
use crate::components::engine::{EngineLimits, EngineMode, RPM};
use crate::components::gearbox::{GearK, Gearbox, LossAt};
use crate::components::ideal_launch;
use crate::components::torque_converter::TorqueConverter;
use crate::tables::{fclamp, fmax, fmin};

/// What every stage needs: the operating point and the driver's demand.
#[derive(Debug, Clone, Copy)]
struct Pre {
    v: f64,
    we: f64,
    /// Gearbox input and wheel speed [rad/s].
    w_in: f64,
    w_w: f64,
    locked: bool,
    running: bool,
    rl: RoadLoad,
    dem: Demand,
    loss: LossAt,
    /// Input torque the driver's demand calls for [N·m].
    t_in_req: f64,
    lim: EngineLimits,
    /// Accessory torque on the engine shaft (conventional car) [N·m].
    t_aux: f64,
    /// Lagged brake torque within its limits [N·m].
    te: f64,
    /// The replayed split command is off: the model's own controller splits.
    own: bool,
}

/// Machine and battery limits, and the electric loads besides the machine.
#[derive(Debug, Clone, Copy)]
struct ElecLimits {
    tm_lo: f64,
    tm_hi: f64,
    pack: Pack,
    p_aux_el: f64,
    p_start_el: f64,
    t_start: f64,
}

/// How the launch device splits the demand: engine torque command, machine torque, the
/// torque through the launch device into the gearbox, and (torque converter) the pump torque.
#[derive(Debug, Clone, Copy)]
struct Split {
    te_cmd: f64,
    tm: f64,
    /// Clutch torque, or the converter's turbine torque, into the gearbox [N·m].
    t_cl: f64,
    /// Torque the launch device takes from the engine: the clutch torque, or the converter's
    /// pump torque [N·m].
    t_engine: f64,
    /// The governor is synchronising the engine to the input shaft (add J_e·dω_in/dt).
    sync_ff: bool,
}

/// The electric path's result.
#[derive(Debug, Clone, Copy, Default)]
struct Elec {
    tm: f64,
    v_batt: f64,
    i_batt: f64,
    p_bus: f64,
    soc_dot: f64,
}

/// Forces at the wheels [N].
#[derive(Debug, Clone, Copy)]
struct Wheel {
    l_gb: f64,
    f_w: f64,
    f_brk: f64,
    f_brk_s: f64,
    f_brk_max: f64,
}

impl Vehicle {
    /// The right-hand side: fills `dx`, returns the intermediate signals. Inlined so that the
    /// stages that discard the signals do not compute or copy them.
    #[inline(always)]
    pub(super) fn deriv<const FULL: bool>(&self, x: &Dyn, d: &Disc, inp: &Inputs, a_ff: f64, dx: &mut X) -> Out {
        let Some(gk) = self.gearbox.gears.get(d.gearbox.gear.wrapping_sub(1)) else {
            // the gear is always 1..=n (events clamp it); a bad one must not go unnoticed
            *dx = X::nan();
            return Out::default();
        };
        let pre = self.pre(x, d, inp, gk, a_ff);
        let el_lim = self.electric_limits(d, inp, &pre);
        let mut split = match &self.launch {
            Launch::Clutch(c) => self.split_clutch(c, x, d, inp, gk, &pre, &el_lim),
            Launch::Converter(tc) => self.split_converter(tc, &pre),
            Launch::Ideal => self.split_ideal(&pre),
        };
        let elec = self.electric(x, inp, &pre, &el_lim, split.tm, &mut dx.acc);
        let fuel = if pre.running && !d.engine.fuel_cut {
            self.engine.fuel_rate(pre.we, pre.te, pre.lim.t_ct)
        } else {
            0.0
        };
        let t_in = if pre.locked {
            pre.te - pre.t_aux + elec.tm
        } else {
            split.t_cl + elec.tm
        };
        let wh = self.wheel(inp, gk, &pre, t_in);

        // power limitation and pedals
        let r = self.body.wheel_radius_m;
        let ig = gk.ig;
        let f_dem = pre.dem.force_n;
        let e = pre.dem.error_mps;
        let t_max_run = if pre.running { pre.lim.t_max } else { 0.0 };
        let f_max_pt = (ig * (t_max_run + el_lim.tm_hi) - pre.loss.sw * pre.loss.c0) / r;
        let accel = if FULL && f_dem > 0.0 {
            fclamp(f_dem / fmax(f_max_pt, 1.0), 0.0, 1.0)
        } else {
            0.0
        };
        // power-limited: the demand exceeds what the powertrain could give in this gear at full
        // load (not a transient such as a shift's torque interruption)
        let power_limited = (f_dem > f_max_pt + 20.0) & (e > 0.5 / 3.6);
        let brake_sat = (f_dem < 0.0) & (wh.f_w > f_dem + 20.0) & (wh.f_brk >= wh.f_brk_max);

        // dynamics
        let a = (wh.f_w - pre.rl.total_n) * gk.inv_m_eff[usize::from(pre.locked)];
        if split.sync_ff {
            split.te_cmd += self.engine.inertia_kg_m2 * gk.k * a;
        }
        let te_cmd = self.finish_engine_command(d, &pre, split.te_cmd);
        let slip = pre.we - pre.w_in;
        dx.dy.v_mps = a;
        dx.dy.engine_rad_s = if pre.locked {
            a * gk.k
        } else {
            let mut dw = (pre.te + el_lim.t_start - pre.t_aux - split.t_engine) * self.engine.inv_je;
            if x.engine_rad_s <= 0.0 && dw < 0.0 {
                dw = 0.0;
            }
            dw
        };
        dx.dy.engine_torque_nm = (te_cmd - x.engine_torque_nm) * self.engine.inv_lag;
        // `&`/`|`, not `&&`/`||`: no side effects, and branch-free evaluation is cheaper here
        let windup = (power_limited & (e > 0.0)) | (brake_sat & (e < 0.0)) | (pre.dem.stopping & (pre.v.abs() < 0.5));
        dx.dy.driver_integral_n = self.driver.integral_rate(&pre.dem, windup);
        dx.dy.soc = elec.soc_dot + inp.soc_dist;
        let t_cl_loss = match self.launch {
            Launch::Clutch(_) => split.t_cl * slip,
            // pump power in minus turbine power out (zero up to rounding for the ideal device)
            Launch::Converter(_) | Launch::Ideal => split.t_engine * pre.we - split.t_cl * pre.w_in,
        };
        Self::accumulate(&mut dx.acc, &pre, &wh, inp, fuel, self.engine.lhv_j_kg, t_cl_loss);
        Out {
            f_w: wh.f_w,
            f_road: pre.rl.total_n,
            f_dem,
            t_in_req: pre.t_in_req,
            te: pre.te,
            tm: elec.tm,
            w_in: pre.w_in,
            fuel,
            v_batt: elec.v_batt,
            i_batt: elec.i_batt,
            p_bus: elec.p_bus,
            soc_dot: elec.soc_dot,
            f_brk: wh.f_brk_s,
            accel,
            brake_pedal: if wh.f_brk_max > 0.0 {
                wh.f_brk / wh.f_brk_max
            } else {
                0.0
            },
            slip: if pre.locked { 0.0 } else { slip },
            power_limited,
        }
    }

    /// Operating point, road load, driver's demand, the gearbox input torque it calls for
    /// (compensating the gearbox loss), and the engine's limits.
    #[inline(always)]
    fn pre(&self, x: &Dyn, d: &Disc, inp: &Inputs, gk: &GearK, a_ff: f64) -> Pre {
        let v = x.v_mps;
        let we = fmax(x.engine_rad_s, 0.0);
        let w_in = v * gk.k;
        let w_w = v * self.body.inv_r;
        let locked = d.coupling.mode == CouplingMode::Locked;
        let m_eff = gk.m_eff[usize::from(locked)];
        let running = d.engine.mode == EngineMode::Run;
        let rl = self.body.road_load(v, inp.sin_a, inp.cos_a, inp.f_load);
        let driver = DriverState {
            integral_n: x.driver_integral_n,
        };
        let dem = self
            .driver
            .demand(&driver, v, inp.speed_ref, m_eff, a_ff, self.st.f_est);
        let loss = Gearbox::loss_at(gk, w_w);
        let t_out_dem = dem.force_n * self.body.wheel_radius_m;
        let t_in_req = Gearbox::input_for(gk, &loss, t_out_dem);
        let lim = self.engine.limits(we, running);
        let t_aux = if self.el.is_none() && running {
            self.aux_w / fmax(we, 0.5 * self.engine.w_idle)
        } else {
            0.0
        };
        let te = fclamp(x.engine_torque_nm, lim.t_ct, lim.t_top);
        Pre {
            v,
            we,
            w_in,
            w_w,
            locked,
            running,
            rl,
            dem,
            loss,
            t_in_req,
            lim,
            t_aux,
            te,
            own: !inp.split_en,
        }
    }

    /// Machine torque limits, the pack, and the electric accessory and starter loads.
    #[inline(always)]
    fn electric_limits(&self, d: &Disc, inp: &Inputs, pre: &Pre) -> ElecLimits {
        let mut l = ElecLimits {
            tm_lo: 0.0,
            tm_hi: 0.0,
            pack: Pack::IDLE,
            p_aux_el: 0.0,
            p_start_el: 0.0,
            t_start: 0.0,
        };
        if let Some(el) = &self.el {
            l.pack = self.st.pack;
            l.p_aux_el = self.aux_w;
            if d.engine.mode == EngineMode::Crank {
                l.t_start = el.hev.t_start;
                l.p_start_el = l.t_start * pre.we * el.hev.inv_eta_start;
            }
            (l.tm_lo, l.tm_hi) = el.machine.limits(pre.w_in, inp.em_en);
        }
        l
    }

    /// The own controller's load-point shift with the clutch locked: extra engine torque
    /// toward the target soc, none beyond the soc window [N·m].
    #[inline(always)]
    fn load_point_shift(&self, el: &Electric, soc: f64, we: f64) -> f64 {
        let b = &el.battery;
        let h = &el.hev;
        let mut pl = h.charge_gain_w * (h.soc_target - soc);
        if soc >= b.soc_max {
            pl = fmin(pl, 0.0);
        }
        if soc <= b.soc_min {
            pl = fmax(pl, 0.0);
        }
        fclamp(pl, -15e3, 15e3) / fmax(we, self.engine.w_idle)
    }

    /// The split through a friction clutch: locked, slipping (launch, synchronisation after a
    /// shift or an engine start, or an overrun downshift) or open.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn split_clutch(
        &self,
        c: &ClutchParams,
        x: &Dyn,
        d: &Disc,
        inp: &Inputs,
        gk: &GearK,
        pre: &Pre,
        l: &ElecLimits,
    ) -> Split {
        let (we, w_in, t_in_req, t_aux, te) = (pre.we, pre.w_in, pre.t_in_req, pre.t_aux, pre.te);
        let own = pre.own;
        let r = self.body.wheel_radius_m;
        let ig = gk.ig;
        let w_idle = self.engine.w_idle;
        let hev_em = self.el.is_some() && inp.em_en;
        let mut s = Split {
            te_cmd: 0.0,
            tm: 0.0,
            t_cl: 0.0,
            t_engine: 0.0,
            sync_ff: false,
        };
        match d.coupling.mode {
            CouplingMode::Locked => {
                if hev_em {
                    let shift = match (&self.el, own) {
                        (Some(el), true) => self.load_point_shift(el, x.soc, we),
                        _ => 0.0,
                    };
                    if own {
                        s.te_cmd = if t_in_req > 0.0 { t_in_req + shift } else { pre.lim.t_ct };
                        s.tm = t_in_req - te;
                    } else {
                        let tm_c = inp.split_f * r / ig;
                        s.tm = tm_c;
                        s.te_cmd = t_in_req - fclamp(tm_c, l.tm_lo, l.tm_hi);
                    }
                } else {
                    s.te_cmd = t_in_req + t_aux;
                }
            }
            CouplingMode::Slip => {
                let slip = we - w_in;
                let tcl_cmd = if hev_em {
                    fclamp(t_in_req, 0.0, 60.0)
                } else {
                    fclamp(t_in_req, 0.0, c.max_torque_nm)
                };
                // The drag term closes a shift's speed gap even at zero demand. Below idle (launch,
                // creeping) the driver lets the clutch transmit the demand only: the drag then
                // pushed harder than the road load at walking pace, the driver braked against
                // his own clutch and the car chattered between slip and open at 1 m/s.
                let drag = if w_in >= w_idle { c.slip_gain_nm_s * slip } else { 0.0 };
                s.t_cl = tcl_cmd * fclamp(slip * (1.0 / SLIP_FULL), -1.0, 1.0) + drag;
                s.t_cl = fclamp(s.t_cl, -c.max_torque_nm, c.max_torque_nm);
                let pedal = fclamp(t_in_req / fmax(self.engine.peak_torque_nm, 1.0), 0.0, 1.0);
                let w_launch = w_idle + c.launch_rpm_above_idle * RPM * pedal;
                let w_tgt = w_in.max(w_launch.min(w_idle.max(w_in) + 400.0));
                let w_tgt = if w_in >= w_idle { w_in } else { w_tgt };
                s.te_cmd = s.t_cl + t_aux + K_GOV * (w_tgt - we);
                // Synchronising to the input shaft, the governor also gives the torque that
                // accelerates the engine with the shaft (J_e·dω_in/dt, added once the
                // acceleration is known). Without it the engine trailed an accelerating shaft
                // by J_e·α/K_GOV (10 rad/s on a US06 launch) and the clutch never locked.
                s.sync_ff = w_in >= w_idle;
                if t_in_req <= 0.0 && slip < 0.0 && w_in >= w_idle {
                    // A downshift on the overrun: no throttle blip; the throttle stays closed and
                    // the clutch, let in, pulls the engine up to the input speed (time constant
                    // J_e/K_GOV). The driveline brakes a little harder meanwhile, as in a car.
                    s.te_cmd = pre.lim.t_ct;
                    s.sync_ff = false;
                    s.t_cl = fclamp(te - t_aux + K_GOV * slip, -c.max_torque_nm, c.max_torque_nm);
                }
                if hev_em {
                    s.tm = if own { t_in_req - s.t_cl } else { inp.split_f * r / ig };
                }
            }
            CouplingMode::Open => {
                s.te_cmd = t_aux + K_GOV * (w_idle - we);
                if hev_em {
                    s.tm = if own { t_in_req } else { inp.split_f * r / ig };
                }
            }
        }
        s.t_engine = s.t_cl;
        s
    }

    /// The split through a torque converter: locked up, the engine gives the demand; else the
    /// engine gives the demand divided by the converter's torque ratio (down to closed
    /// throttle), and at least what its idle governor needs to hold idle against the pump (the
    /// larger wins).
    #[inline(always)]
    fn split_converter(&self, tc: &TorqueConverter, pre: &Pre) -> Split {
        if pre.locked {
            return Split {
                te_cmd: pre.t_in_req + pre.t_aux,
                tm: 0.0,
                t_cl: 0.0,
                t_engine: 0.0,
                sync_ff: false,
            };
        }
        let ct = tc.torques(pre.we, pre.w_in);
        // the turbine gives TR × the pump's torque, which at steady engine speed is the
        // engine's less its accessories; negative demands too (on the coast side TR = 1): a
        // closed throttle would brake the car through the converter harder than asked
        let drive = pre.t_in_req / ct.ratio + pre.t_aux;
        let idle = ct.pump_nm + pre.t_aux + K_GOV * (self.engine.w_idle - pre.we);
        Split {
            te_cmd: fmax(drive, idle),
            tm: 0.0,
            t_cl: ct.turbine_nm,
            t_engine: ct.pump_nm,
            sync_ff: false,
        }
    }

    /// The split through the ideal launch device: locked, the engine gives the demand; else
    /// the device passes the demanded input torque on power balance, at most what the engine
    /// gives now beyond its accessories and its idle governor, which holds it at idle.
    #[inline(always)]
    fn split_ideal(&self, pre: &Pre) -> Split {
        if pre.locked {
            return Split {
                te_cmd: pre.t_in_req + pre.t_aux,
                tm: 0.0,
                t_cl: 0.0,
                t_engine: 0.0,
                sync_ff: false,
            };
        }
        let governor = K_GOV * (self.engine.w_idle - pre.we);
        let t = ideal_launch::torques(pre.t_in_req, pre.te - pre.t_aux - governor, pre.we, pre.w_in);
        Split {
            te_cmd: t.pump_wanted_nm + pre.t_aux + governor,
            tm: 0.0,
            t_cl: t.turbine_nm,
            t_engine: t.pump_nm,
            sync_ff: false,
        }
    }

    /// The final engine command: the idle governor beside the demand with the launch device
    /// locked, closed throttle when off or cut, the fuelled floor without fuel cut-off, and
    /// the limits.
    #[inline(always)]
    fn finish_engine_command(&self, d: &Disc, pre: &Pre, te_cmd: f64) -> f64 {
        let mut te_cmd = te_cmd;
        if pre.locked && pre.running {
            // The idle-speed controller stays on beside the driver's demand (the larger wins):
            // dragged below idle on the overrun, the engine is fuelled before the clutch opens
            // at 0.9·idle. Without it the engine coasted to the clutch opening at zero fuel and
            // then bogged to 470 rpm before its governor caught it.
            te_cmd = fmax(te_cmd, pre.t_aux + K_GOV * (self.engine.w_idle - pre.we));
        }
        if !pre.running || d.engine.fuel_cut {
            te_cmd = pre.lim.t_ct;
        } else if !self.engine.fuel_cut_off {
            te_cmd = fmax(te_cmd, self.engine.fired_floor(pre.we, pre.lim.t_ct, pre.t_aux));
        }
        fclamp(te_cmd, pre.lim.t_ct, pre.lim.t_top)
    }

    /// Machine torque within its limits, the soc window (own controller) and the battery's
    /// power limits; the pack current, soc rate and the electric energy rates.
    #[inline(always)]
    fn electric(&self, x: &Dyn, inp: &Inputs, pre: &Pre, l: &ElecLimits, tm: f64, acc: &mut Acc) -> Elec {
        let Some(el) = &self.el else {
            acc.energy_battery_j = 0.0;
            acc.loss_battery_j = 0.0;
            acc.loss_machine_j = 0.0;
            acc.energy_aux_j = pre.t_aux * pre.we;
            acc.loss_starter_j = 0.0;
            return Elec::default();
        };
        let (mc, b) = (&el.machine, &el.battery);
        let own = pre.own;
        let w_in = pre.w_in;
        let mut lo = l.tm_lo;
        if own & (x.soc >= b.soc_max) & inp.brk_en {
            lo = fmax(lo, 0.0);
        }
        let mut hi = l.tm_hi;
        if own & (x.soc <= b.soc_min) & inp.ice_en {
            hi = fmin(hi, 0.0);
        }
        let mut tm = fclamp(tm, fmin(lo, 0.0), fmax(hi, 0.0));
        let Pack {
            voc,
            r_dis: rd,
            r_chg: rc,
            p_max,
            p_min,
        } = l.pack;
        let mut p_el = mc.power(tm, w_in);
        let avail_hi = p_max - l.p_aux_el - l.p_start_el;
        let avail_lo = p_min - l.p_aux_el - l.p_start_el;
        if p_el > avail_hi && p_el > 0.0 {
            tm *= fclamp(fmax(avail_hi, 0.0) / p_el, 0.0, 1.0);
            p_el = mc.power(tm, w_in);
        } else if p_el < avail_lo && p_el < 0.0 {
            tm *= fclamp(fmin(avail_lo, 0.0) / p_el, 0.0, 1.0);
            p_el = mc.power(tm, w_in);
        }
        let p_bus = fmin(p_el + l.p_aux_el + l.p_start_el, p_max);
        let rr = if p_bus > 0.0 { rd } else { rc };
        let disc = fmax(voc * voc - 4.0 * rr * p_bus, 0.0);
        // (voc − √disc)/(2R): the cancellation at small power costs ~1e-13 A, and it saves a
        // division in the hot loop
        let i_batt = (voc - disc.sqrt()) * (0.5 / rr);
        let v_batt = voc - rr * i_batt;
        let eta = if i_batt < 0.0 { b.cell.coulombic_eff } else { 1.0 };
        let soc_dot = -i_batt * eta * b.inv_q_as;
        acc.energy_battery_j = voc * i_batt;
        acc.loss_battery_j = rr * i_batt * i_batt;
        // the bus balance: p_bus = p_el + aux + starter; losses of the machine:
        acc.loss_machine_j = p_el - tm * w_in;
        // p_bus may be clipped at p_max; the clipped part is taken from the machine's loss
        // bookkeeping so the balance stays exact (happens only at the discharge limit).
        acc.loss_machine_j -= p_el + l.p_aux_el + l.p_start_el - p_bus;
        acc.energy_aux_j = l.p_aux_el;
        acc.loss_starter_j = l.p_start_el - l.t_start * pre.we;
        Elec {
            tm,
            v_batt,
            i_batt,
            p_bus,
            soc_dot,
        }
    }

    /// Gearbox output, gearbox loss and friction brakes for gearbox input torque `t_in`.
    #[inline(always)]
    fn wheel(&self, inp: &Inputs, gk: &GearK, pre: &Pre, t_in: f64) -> Wheel {
        let t_out_nom = gk.ig * t_in;
        let l_gb = pre.loss.c0 + pre.loss.c1 * t_out_nom.abs();
        let f_pt = (t_out_nom - pre.loss.sw * l_gb) * self.body.inv_r;
        let f_dem = pre.dem.force_n;
        let f_brk_max = if inp.brk_en { self.body.m_g } else { 0.0 };
        let mut f_brk = if f_dem < f_pt { fmax(f_pt - f_dem, 0.0) } else { 0.0 };
        if (f_dem > 0.0) & pre.own {
            // a replayed split may command more machine force than wanted: brakes take the excess
            f_brk = 0.0;
        }
        if pre.dem.stopping && pre.v.abs() < 0.3 {
            f_brk = fmax(f_brk, self.driver.f_hold);
        }
        let f_brk = fmin(f_brk, f_brk_max);
        let f_brk_s = f_brk * pre.rl.sv;
        Wheel {
            l_gb,
            f_w: f_pt - f_brk_s,
            f_brk,
            f_brk_s,
            f_brk_max,
        }
    }

    /// The quadratures' rates: fuel, the energy accounts and the distance.
    #[inline(always)]
    fn accumulate(acc: &mut Acc, pre: &Pre, wh: &Wheel, inp: &Inputs, fuel: f64, lhv: f64, t_cl_loss: f64) {
        let v = pre.v;
        acc.fuel_kg = fuel;
        acc.fuel_added_kg = inp.fuel_add;
        acc.energy_fuel_j = fuel * lhv;
        acc.loss_engine_j = acc.energy_fuel_j - pre.te * pre.we;
        acc.loss_gearbox_j = pre.loss.sw * wh.l_gb * pre.w_w;
        acc.loss_clutch_j = if pre.locked { 0.0 } else { t_cl_loss };
        acc.loss_brake_j = wh.f_brk_s * v;
        acc.work_aero_j = pre.rl.aero_n * v;
        acc.work_rolling_j = pre.rl.rolling_n * v;
        acc.work_grade_j = pre.rl.grade_n * v;
        acc.work_load_j = inp.f_load * v;
        acc.distance_m = v;
    }
}
