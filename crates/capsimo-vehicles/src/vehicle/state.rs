//! The vehicle's continuous state: the states under error control (`Dyn`) and the
//! quadratures the derivative integrates beside them (`Acc`: fuel, energy accounts,
//! distance), each a struct with named fields, and the field-wise arithmetic the solvers use.

/// Declares a state struct of `f64` fields and its field-wise arithmetic. Every operation
/// runs over the fields in declaration order, with the same floating-point expression per
/// field that the solvers would write for one element.
macro_rules! state_struct {
    ($(#[$m:meta])* $name:ident { $($(#[$fm:meta])* $f:ident,)* }) => {
        $(#[$m])*
        // `repr(C)`: the fields lie in declaration order, as in the `[f64; N]` block the
        // element-wise operations below copy them into, so that copy is a plain move the
        // compiler can fold away; the arithmetic itself reads only the block
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        #[repr(C)]
        pub struct $name {
            $($(#[$fm])* pub $f: f64,)*
        }

        // (not every state uses every operation)
        #[allow(dead_code)]
        impl $name {
            /// `self + a·k`.
            #[inline(always)]
            pub fn plus_scaled(&self, a: f64, k: &Self) -> Self {
                $name { $($f: self.$f + a * k.$f,)* }
            }

            /// Number of fields.
            const N: usize = [$(stringify!($f)),*].len();

            /// The fields in declaration order, as a block for the element-wise arithmetic.
            #[inline(always)]
            fn fields_block(&self) -> [f64; Self::N] {
                [$(self.$f),*]
            }

            /// The inverse of [`Self::fields_block`].
            #[inline(always)]
            fn from_block(b: [f64; Self::N]) -> Self {
                let [$($f),*] = b;
                $name { $($f),* }
            }

            /// The RK4 update `self += h6·(k1 + 2·k2 + 2·k3 + k4)`, the same expression per
            /// field, run over the fields as one block: a loop the compiler vectorises, where
            /// the field-by-field form stayed scalar (53.6 M against 35.8 M instructions on the
            /// HEV's NEDC + WLTC run).
            #[inline(always)]
            pub fn rk4_update(&mut self, h6: f64, k1: &Self, k2: &Self, k3: &Self, k4: &Self) {
                let (mut s, a1, a2, a3, a4) = (self.fields_block(), k1.fields_block(), k2.fields_block(), k3.fields_block(), k4.fields_block());
                for i in 0..Self::N {
                    s[i] += h6 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]);
                }
                *self = Self::from_block(s);
            }

            /// `self + h·Σ_j c[j]·k[j]` (sum in order, zero coefficients included).
            #[inline(always)]
            pub fn plus_combination(&self, h: f64, c: &[f64], k: &[&Self]) -> Self {
                $name {
                    $($f: {
                        let mut acc = 0.0;
                        for (cj, kj) in c.iter().zip(k) {
                            acc += cj * kj.$f;
                        }
                        self.$f + h * acc
                    },)*
                }
            }

            /// Σ_j c[j]·k[j] field by field (the error estimate of an embedded pair).
            #[inline(always)]
            pub fn combination(c: &[f64], k: &[&Self]) -> Self {
                $name {
                    $($f: {
                        let mut acc = 0.0;
                        for (cj, kj) in c.iter().zip(k) {
                            acc += cj * kj.$f;
                        }
                        acc
                    },)*
                }
            }

            /// NaN exactly when a field is not finite (`v·0` is NaN only for non-finite `v`).
            #[inline(always)]
            pub fn nan_probe(&self) -> f64 {
                0.0 $(+ self.$f * 0.0)*
            }

            /// Every field set to NaN.
            pub fn nan() -> Self {
                $name { $($f: f64::NAN,)* }
            }
        }
    };
}

state_struct! {
    /// States under error control: the derivative reads only these.
    Dyn {
        /// Vehicle speed [m/s].
        v_mps,
        /// Engine speed [rad/s].
        engine_rad_s,
        /// Engine brake torque, lagged [N·m].
        engine_torque_nm,
        /// Driver's integral term [N].
        driver_integral_n,
        /// Battery state of charge [1].
        soc,
    }
}

state_struct! {
    /// Quadratures: integrated beside the dynamics, never read by the derivative.
    Acc {
        /// Fuel burnt [kg].
        fuel_kg,
        /// Fuel added through the `fuel_add` input [kg].
        fuel_added_kg,
        /// Fuel chemical energy burnt [J].
        energy_fuel_j,
        /// Battery chemical energy out, ∫OCV·I dt [J].
        energy_battery_j,
        loss_engine_j,
        loss_machine_j,
        loss_battery_j,
        loss_gearbox_j,
        loss_clutch_j,
        loss_brake_j,
        work_aero_j,
        work_rolling_j,
        work_grade_j,
        work_load_j,
        energy_aux_j,
        loss_starter_j,
        distance_m,
    }
}

/// The whole continuous state (or a derivative of it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct X {
    pub dy: Dyn,
    pub acc: Acc,
}

impl X {
    /// The RK4 update over every field.
    #[inline(always)]
    pub fn rk4_update(&mut self, h: f64, k1: &X, k2: &X, k3: &X, k4: &X) {
        let h6 = h / 6.0;
        self.dy.rk4_update(h6, &k1.dy, &k2.dy, &k3.dy, &k4.dy);
        self.acc.rk4_update(h6, &k1.acc, &k2.acc, &k3.acc, &k4.acc);
    }

    /// NaN exactly when some field is not finite.
    #[inline(always)]
    pub fn nan_probe(&self) -> f64 {
        self.dy.nan_probe() + self.acc.nan_probe()
    }

    pub fn nan() -> Self {
        X {
            dy: Dyn::nan(),
            acc: Acc::nan(),
        }
    }
}

/// Nominal magnitudes of the controlled states, scaling the adaptive solver's absolute
/// tolerance: speed 1 m/s, engine speed 10 rad/s, torque 10 N·m, driver integral 100 N, soc 1.
pub const NOMINAL: Dyn = Dyn {
    v_mps: 1.0,
    engine_rad_s: 10.0,
    engine_torque_nm: 10.0,
    driver_integral_n: 100.0,
    soc: 1.0,
};

/// An accumulator, by name, for the signals that read them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AccField {
    EnergyFuel,
    EnergyBattery,
    LossEngine,
    LossMachine,
    LossBattery,
    LossGearbox,
    LossClutch,
    LossBrake,
    WorkAero,
    WorkRolling,
    WorkGrade,
    WorkLoad,
    EnergyAux,
    LossStarter,
    Distance,
}

impl Acc {
    /// The value of one accumulator.
    pub fn get(&self, f: AccField) -> f64 {
        match f {
            AccField::EnergyFuel => self.energy_fuel_j,
            AccField::EnergyBattery => self.energy_battery_j,
            AccField::LossEngine => self.loss_engine_j,
            AccField::LossMachine => self.loss_machine_j,
            AccField::LossBattery => self.loss_battery_j,
            AccField::LossGearbox => self.loss_gearbox_j,
            AccField::LossClutch => self.loss_clutch_j,
            AccField::LossBrake => self.loss_brake_j,
            AccField::WorkAero => self.work_aero_j,
            AccField::WorkRolling => self.work_rolling_j,
            AccField::WorkGrade => self.work_grade_j,
            AccField::WorkLoad => self.work_load_j,
            AccField::EnergyAux => self.energy_aux_j,
            AccField::LossStarter => self.loss_starter_j,
            AccField::Distance => self.distance_m,
        }
    }
}
