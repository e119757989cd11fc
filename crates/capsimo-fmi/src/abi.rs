//! One face over the C interfaces of FMI 2.0 and FMI 3.0: every call an
//! instance makes (initialization, typed get/set of values as reals, the
//! co-simulation step, the model-exchange functions, FMU states) dispatched
//! to the loaded fmi2 or fmi3 function, returning the status code and the
//! name of the function for messages. The callers (import, me) decide what a
//! status means for the instance.

use crate::description::{FmiVersion, VarType};
use crate::ffi::{self, Api, Api3, Fmi2EventInfo, Fmi2FmuState};
use std::ffi::{c_int, c_void};

/// The loaded functions of one FMU binary.
pub(crate) enum Abi {
    V2(Api),
    V3(Api3),
}

/// The outcome of one C call: the function called and its status code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Call {
    pub function: &'static str,
    pub status: c_int,
}

impl Call {
    fn new(function: &'static str, status: c_int) -> Self {
        Call { function, status }
    }

    /// OK or Warning.
    pub fn ok(self) -> bool {
        matches!(self.status, ffi::FMI2_OK | ffi::FMI2_WARNING)
    }
}

/// What fmi3DoStep reports besides its status (FMI 2.0: from the status queries after Discard).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct StepInfo {
    pub event_handling_needed: bool,
    pub terminate_simulation: bool,
    pub early_return: bool,
    pub last_successful_time: f64,
}

/// What an event update (fmi2NewDiscreteStates, fmi3UpdateDiscreteStates) reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct EventInfo {
    pub discrete_states_need_update: bool,
    pub terminate_simulation: bool,
    pub nominals_changed: bool,
    pub values_changed: bool,
    pub next_event_time: Option<f64>,
}

/// Up to this many values are converted on the stack (no allocation for scalars and short arrays).
const STACK: usize = 16;

/// Run `f` on a buffer of `n` default values of `T`: on the stack when it is short.
fn with_buf<T: Copy + Default, R>(n: usize, f: impl FnOnce(&mut [T]) -> R) -> R {
    if n <= STACK {
        let mut a = [T::default(); STACK];
        f(&mut a[..n])
    } else {
        let mut v = vec![T::default(); n];
        f(&mut v)
    }
}

macro_rules! get3 {
    ($api:expr, $c:expr, $vr:expr, $out:expr, $field:ident, $t:ty, $name:literal) => {{
        let n = $out.len();
        let st = with_buf::<$t, c_int>(n, |buf| {
            // SAFETY: one value reference in, `n` values out (the variable's
            // size, checked by the caller), all valid for the call.
            let st = unsafe { ($api.$field)($c, &$vr, 1, buf.as_mut_ptr(), n) };
            for (o, v) in $out.iter_mut().zip(buf.iter()) {
                *o = *v as f64;
            }
            st
        });
        Call::new($name, st)
    }};
}

macro_rules! set3 {
    ($api:expr, $c:expr, $vr:expr, $vals:expr, $field:ident, $t:ty, $name:literal) => {{
        let n = $vals.len();
        let st = with_buf::<$t, c_int>(n, |buf| {
            for (b, v) in buf.iter_mut().zip($vals.iter()) {
                *b = *v as $t;
            }
            // SAFETY: one value reference and `n` values, valid for the call.
            unsafe { ($api.$field)($c, &$vr, 1, buf.as_ptr(), n) }
        });
        Call::new($name, st)
    }};
}

impl Abi {
    pub fn version(&self) -> FmiVersion {
        match self {
            Abi::V2(_) => FmiVersion::V2,
            Abi::V3(_) => FmiVersion::V3,
        }
    }

    /// What fmi2GetVersion / fmi3GetVersion returned.
    pub fn binary_version(&self) -> &str {
        match self {
            Abi::V2(a) => &a.version,
            Abi::V3(a) => &a.version,
        }
    }

    /// fmi2GetTypesPlatform's answer (FMI 3.0 has none: empty).
    pub fn types_platform(&self) -> &str {
        match self {
            Abi::V2(a) => &a.types_platform,
            Abi::V3(_) => "",
        }
    }

    /// The name of a status code, for messages.
    pub fn status_name(&self, status: c_int) -> &'static str {
        ffi::status_name_of(self.version(), status)
    }

    /// Set up the experiment and enter Initialization Mode (FMI 2.0:
    /// fmi2SetupExperiment then fmi2EnterInitializationMode; FMI 3.0:
    /// fmi3EnterInitializationMode with the same arguments). Start values are
    /// set by the caller before this, in Instantiated mode.
    pub fn setup_experiment(&self, c: *mut c_void, tolerance: Option<f64>, t0: f64, stop: Option<f64>) -> Call {
        match self {
            Abi::V2(a) => {
                let (td, t) = tolerance.map_or((ffi::FMI2_FALSE, 0.0), |t| (ffi::FMI2_TRUE, t));
                let (sd, s) = stop.map_or((ffi::FMI2_FALSE, 0.0), |s| (ffi::FMI2_TRUE, s));
                // SAFETY: `c` is a live component in the Instantiated state.
                Call::new("fmi2SetupExperiment", unsafe {
                    (a.setup_experiment)(c, td, t, t0, sd, s)
                })
            }
            Abi::V3(_) => Call::new("fmi3EnterInitializationMode", ffi::FMI2_OK),
        }
    }

    pub fn enter_initialization_mode(
        &self,
        c: *mut c_void,
        tolerance: Option<f64>,
        t0: f64,
        stop: Option<f64>,
    ) -> Call {
        match self {
            // SAFETY: `c` is live, after fmi2SetupExperiment.
            Abi::V2(a) => Call::new("fmi2EnterInitializationMode", unsafe {
                (a.enter_initialization_mode)(c)
            }),
            Abi::V3(a) => {
                let (td, t) = tolerance.map_or((false, 0.0), |t| (true, t));
                let (sd, s) = stop.map_or((false, 0.0), |s| (true, s));
                // SAFETY: `c` is a live instance in the Instantiated state.
                Call::new("fmi3EnterInitializationMode", unsafe {
                    (a.enter_initialization_mode)(c, td, t, t0, sd, s)
                })
            }
        }
    }

    pub fn exit_initialization_mode(&self, c: *mut c_void) -> Call {
        match self {
            // SAFETY: `c` is live and in Initialization Mode.
            Abi::V2(a) => Call::new("fmi2ExitInitializationMode", unsafe { (a.exit_initialization_mode)(c) }),
            // SAFETY: as above.
            Abi::V3(a) => Call::new("fmi3ExitInitializationMode", unsafe { (a.exit_initialization_mode)(c) }),
        }
    }

    pub fn terminate(&self, c: *mut c_void) -> Call {
        match self {
            // SAFETY: `c` is live and initialized.
            Abi::V2(a) => Call::new("fmi2Terminate", unsafe { (a.terminate)(c) }),
            // SAFETY: as above.
            Abi::V3(a) => Call::new("fmi3Terminate", unsafe { (a.terminate)(c) }),
        }
    }

    pub fn reset(&self, c: *mut c_void) -> Call {
        match self {
            // SAFETY: `c` is live and not after a Fatal status.
            Abi::V2(a) => Call::new("fmi2Reset", unsafe { (a.reset)(c) }),
            // SAFETY: as above.
            Abi::V3(a) => Call::new("fmi3Reset", unsafe { (a.reset)(c) }),
        }
    }

    /// Free the instance.
    ///
    /// # Safety
    /// `c` came from this library's instantiate function and is freed once.
    pub unsafe fn free(&self, c: *mut c_void) {
        match self {
            // SAFETY: the caller's contract.
            Abi::V2(a) => unsafe { (a.free_instance)(c) },
            // SAFETY: the caller's contract.
            Abi::V3(a) => unsafe { (a.free_instance)(c) },
        }
    }

    /// Read the `out.len()` values of variable `vr` of type `t` as reals.
    pub fn get(&self, c: *mut c_void, t: VarType, vr: u32, out: &mut [f64]) -> Call {
        match self {
            Abi::V2(a) => {
                let n = out.len();
                match t {
                    VarType::Real => {
                        // SAFETY: `n` value references of one variable each
                        // (FMI 2.0 has no arrays: n is 1), `n` values out.
                        Call::new("fmi2GetReal", unsafe {
                            (a.get_real)(c, &vr, n.min(1), out.as_mut_ptr())
                        })
                    }
                    VarType::Integer | VarType::Enumeration | VarType::Boolean => {
                        let mut v: ffi::Fmi2Integer = 0;
                        let (f, name) = if t == VarType::Boolean {
                            (a.get_boolean, "fmi2GetBoolean")
                        } else {
                            (a.get_integer, "fmi2GetInteger")
                        };
                        // SAFETY: one value reference in, one integer out, on the stack.
                        let st = unsafe { f(c, &vr, 1, &mut v) };
                        if let Some(o) = out.first_mut() {
                            *o = if t == VarType::Boolean {
                                f64::from(u8::from(v != 0))
                            } else {
                                f64::from(v)
                            };
                        }
                        Call::new(name, st)
                    }
                    _ => Call::new("fmi2Get", ffi::FMI2_ERROR),
                }
            }
            Abi::V3(a) => match t {
                VarType::Float64 => {
                    let n = out.len();
                    // SAFETY: one value reference, `n` values out.
                    Call::new("fmi3GetFloat64", unsafe {
                        (a.get_float64)(c, &vr, 1, out.as_mut_ptr(), n)
                    })
                }
                VarType::Float32 => get3!(a, c, vr, out, get_float32, f32, "fmi3GetFloat32"),
                VarType::Int8 => get3!(a, c, vr, out, get_int8, i8, "fmi3GetInt8"),
                VarType::UInt8 => get3!(a, c, vr, out, get_uint8, u8, "fmi3GetUInt8"),
                VarType::Int16 => get3!(a, c, vr, out, get_int16, i16, "fmi3GetInt16"),
                VarType::UInt16 => get3!(a, c, vr, out, get_uint16, u16, "fmi3GetUInt16"),
                VarType::Int32 => get3!(a, c, vr, out, get_int32, i32, "fmi3GetInt32"),
                VarType::UInt32 => get3!(a, c, vr, out, get_uint32, u32, "fmi3GetUInt32"),
                VarType::Int64 | VarType::Enumeration => get3!(a, c, vr, out, get_int64, i64, "fmi3GetInt64"),
                VarType::UInt64 => get3!(a, c, vr, out, get_uint64, u64, "fmi3GetUInt64"),
                VarType::Boolean => {
                    let n = out.len();
                    let st = with_buf::<bool, c_int>(n, |buf| {
                        // SAFETY: one value reference, `n` booleans out.
                        let st = unsafe { (a.get_boolean)(c, &vr, 1, buf.as_mut_ptr(), n) };
                        for (o, b) in out.iter_mut().zip(buf.iter()) {
                            *o = f64::from(u8::from(*b));
                        }
                        st
                    });
                    Call::new("fmi3GetBoolean", st)
                }
                _ => Call::new("fmi3Get", ffi::FMI2_ERROR),
            },
        }
    }

    /// Write the `vals.len()` values of variable `vr` of type `t` (checked
    /// against the type by the caller).
    pub fn set(&self, c: *mut c_void, t: VarType, vr: u32, vals: &[f64]) -> Call {
        match self {
            Abi::V2(a) => {
                let Some(&v) = vals.first() else {
                    return Call::new("fmi2Set", ffi::FMI2_OK);
                };
                match t {
                    // SAFETY: one value reference and one value on the stack.
                    VarType::Real => Call::new("fmi2SetReal", unsafe { (a.set_real)(c, &vr, 1, &v) }),
                    VarType::Integer | VarType::Enumeration => {
                        let iv = v as ffi::Fmi2Integer;
                        // SAFETY: as above.
                        Call::new("fmi2SetInteger", unsafe { (a.set_integer)(c, &vr, 1, &iv) })
                    }
                    VarType::Boolean => {
                        let bv = if v != 0.0 { ffi::FMI2_TRUE } else { ffi::FMI2_FALSE };
                        // SAFETY: as above.
                        Call::new("fmi2SetBoolean", unsafe { (a.set_boolean)(c, &vr, 1, &bv) })
                    }
                    _ => Call::new("fmi2Set", ffi::FMI2_ERROR),
                }
            }
            Abi::V3(a) => match t {
                VarType::Float64 => {
                    // SAFETY: one value reference and `vals.len()` values.
                    Call::new("fmi3SetFloat64", unsafe {
                        (a.set_float64)(c, &vr, 1, vals.as_ptr(), vals.len())
                    })
                }
                VarType::Float32 => set3!(a, c, vr, vals, set_float32, f32, "fmi3SetFloat32"),
                VarType::Int8 => set3!(a, c, vr, vals, set_int8, i8, "fmi3SetInt8"),
                VarType::UInt8 => set3!(a, c, vr, vals, set_uint8, u8, "fmi3SetUInt8"),
                VarType::Int16 => set3!(a, c, vr, vals, set_int16, i16, "fmi3SetInt16"),
                VarType::UInt16 => set3!(a, c, vr, vals, set_uint16, u16, "fmi3SetUInt16"),
                VarType::Int32 => set3!(a, c, vr, vals, set_int32, i32, "fmi3SetInt32"),
                VarType::UInt32 => set3!(a, c, vr, vals, set_uint32, u32, "fmi3SetUInt32"),
                VarType::Int64 | VarType::Enumeration => set3!(a, c, vr, vals, set_int64, i64, "fmi3SetInt64"),
                VarType::UInt64 => set3!(a, c, vr, vals, set_uint64, u64, "fmi3SetUInt64"),
                VarType::Boolean => {
                    let n = vals.len();
                    let st = with_buf::<bool, c_int>(n, |buf| {
                        for (b, v) in buf.iter_mut().zip(vals) {
                            *b = *v != 0.0;
                        }
                        // SAFETY: one value reference and `n` booleans.
                        unsafe { (a.set_boolean)(c, &vr, 1, buf.as_ptr(), n) }
                    });
                    Call::new("fmi3SetBoolean", st)
                }
                _ => Call::new("fmi3Set", ffi::FMI2_ERROR),
            },
        }
    }

    /// One co-simulation step. FMI 2.0: fmi2DoStep, and after fmi2Discard the
    /// status queries (fmi2Terminated, fmi2LastSuccessfulTime) as FMPy asks
    /// them; FMI 3.0: fmi3DoStep with its outputs.
    pub fn do_step(&self, c: *mut c_void, t: f64, h: f64, no_set_prior: bool) -> (Call, StepInfo) {
        match self {
            Abi::V2(a) => {
                let np = if no_set_prior { ffi::FMI2_TRUE } else { ffi::FMI2_FALSE };
                // SAFETY: `c` is live and in Step mode (checked by the callers).
                let st = unsafe { (a.do_step)(c, t, h, np) };
                let mut info = StepInfo {
                    last_successful_time: t + h,
                    ..Default::default()
                };
                if st == ffi::FMI2_DISCARD {
                    if let Some(get_bool) = a.get_boolean_status {
                        let mut term = ffi::FMI2_FALSE;
                        // SAFETY: `comp` is live; one fmi2Boolean out on the stack.
                        let s = unsafe { get_bool(c, ffi::FMI2_TERMINATED, &mut term) };
                        info.terminate_simulation = matches!(s, ffi::FMI2_OK | ffi::FMI2_WARNING) && term != 0;
                    }
                    info.last_successful_time = t;
                    if info.terminate_simulation {
                        let mut last = f64::NAN;
                        let s = match a.get_real_status {
                            // SAFETY: as above, one fmi2Real out.
                            Some(g) => unsafe { g(c, ffi::FMI2_LAST_SUCCESSFUL_TIME, &mut last) },
                            None => ffi::FMI2_ERROR,
                        };
                        // Without a usable last successful time, nothing of the step counts.
                        if matches!(s, ffi::FMI2_OK | ffi::FMI2_WARNING) && last.is_finite() {
                            info.last_successful_time = last;
                        }
                    }
                }
                (Call::new("fmi2DoStep", st), info)
            }
            Abi::V3(a) => {
                let Some(step) = a.do_step else {
                    return (Call::new("fmi3DoStep", ffi::FMI2_ERROR), StepInfo::default());
                };
                let (mut ev, mut term, mut early, mut last) = (false, false, false, f64::NAN);
                // SAFETY: `c` is live and in Step Mode; the four outputs are on the stack.
                let st = unsafe { step(c, t, h, no_set_prior, &mut ev, &mut term, &mut early, &mut last) };
                (
                    Call::new("fmi3DoStep", st),
                    StepInfo {
                        event_handling_needed: ev,
                        terminate_simulation: term,
                        early_return: early,
                        last_successful_time: last,
                    },
                )
            }
        }
    }

    /// FMI 3.0 fmi3EnterStepMode (co-simulation after Event Mode).
    pub fn enter_step_mode(&self, c: *mut c_void) -> Call {
        match self {
            Abi::V3(Api3 {
                enter_step_mode: Some(f),
                ..
            }) => {
                // SAFETY: `c` is live and in Initialization or Event Mode.
                Call::new("fmi3EnterStepMode", unsafe { f(c) })
            }
            _ => Call::new("fmi3EnterStepMode", ffi::FMI2_ERROR),
        }
    }

    pub fn enter_event_mode(&self, c: *mut c_void) -> Call {
        match self {
            Abi::V2(a) => match &a.me {
                // SAFETY: `c` is live (Continuous-Time Mode).
                Some(me) => Call::new("fmi2EnterEventMode", unsafe { (me.enter_event_mode)(c) }),
                None => Call::new("fmi2EnterEventMode", ffi::FMI2_ERROR),
            },
            // SAFETY: `c` is live (Step or Continuous-Time Mode).
            Abi::V3(a) => Call::new("fmi3EnterEventMode", unsafe { (a.enter_event_mode)(c) }),
        }
    }

    /// One event update: fmi2NewDiscreteStates / fmi3UpdateDiscreteStates.
    pub fn update_discrete_states(&self, c: *mut c_void) -> (Call, EventInfo) {
        match self {
            Abi::V2(a) => {
                let Some(me) = &a.me else {
                    return (
                        Call::new("fmi2NewDiscreteStates", ffi::FMI2_ERROR),
                        EventInfo::default(),
                    );
                };
                let mut e = Fmi2EventInfo::default();
                // SAFETY: `c` is live in Event Mode; `e` is an fmi2EventInfo on the stack.
                let st = unsafe { (me.new_discrete_states)(c, &mut e) };
                (
                    Call::new("fmi2NewDiscreteStates", st),
                    EventInfo {
                        discrete_states_need_update: e.new_discrete_states_needed != 0,
                        terminate_simulation: e.terminate_simulation != 0,
                        nominals_changed: e.nominals_of_continuous_states_changed != 0,
                        values_changed: e.values_of_continuous_states_changed != 0,
                        next_event_time: (e.next_event_time_defined != 0).then_some(e.next_event_time),
                    },
                )
            }
            Abi::V3(a) => {
                let (mut upd, mut term, mut nom, mut val, mut def, mut t) = (false, false, false, false, false, 0.0);
                // SAFETY: `c` is live in Event Mode; the outputs are on the stack.
                let st =
                    unsafe { (a.update_discrete_states)(c, &mut upd, &mut term, &mut nom, &mut val, &mut def, &mut t) };
                (
                    Call::new("fmi3UpdateDiscreteStates", st),
                    EventInfo {
                        discrete_states_need_update: upd,
                        terminate_simulation: term,
                        nominals_changed: nom,
                        values_changed: val,
                        next_event_time: def.then_some(t),
                    },
                )
            }
        }
    }

    pub fn enter_continuous_time_mode(&self, c: *mut c_void) -> Call {
        match self {
            Abi::V2(Api { me: Some(me), .. }) => {
                // SAFETY: `c` is live in Event Mode.
                Call::new("fmi2EnterContinuousTimeMode", unsafe {
                    (me.enter_continuous_time_mode)(c)
                })
            }
            Abi::V3(Api3 { me: Some(me), .. }) => {
                // SAFETY: as above.
                Call::new("fmi3EnterContinuousTimeMode", unsafe {
                    (me.enter_continuous_time_mode)(c)
                })
            }
            _ => Call::new("EnterContinuousTimeMode", ffi::FMI2_ERROR),
        }
    }

    /// fmi2/fmi3CompletedIntegratorStep: (call, enter event mode, terminate simulation).
    pub fn completed_integrator_step(&self, c: *mut c_void, no_set_prior: bool) -> (Call, bool, bool) {
        match self {
            Abi::V2(Api { me: Some(me), .. }) => {
                let (mut ev, mut term) = (ffi::FMI2_FALSE, ffi::FMI2_FALSE);
                let np = if no_set_prior { ffi::FMI2_TRUE } else { ffi::FMI2_FALSE };
                // SAFETY: `c` is live in Continuous-Time Mode; outputs on the stack.
                let st = unsafe { (me.completed_integrator_step)(c, np, &mut ev, &mut term) };
                (Call::new("fmi2CompletedIntegratorStep", st), ev != 0, term != 0)
            }
            Abi::V3(Api3 { me: Some(me), .. }) => {
                let (mut ev, mut term) = (false, false);
                // SAFETY: as above.
                let st = unsafe { (me.completed_integrator_step)(c, no_set_prior, &mut ev, &mut term) };
                (Call::new("fmi3CompletedIntegratorStep", st), ev, term)
            }
            _ => (Call::new("CompletedIntegratorStep", ffi::FMI2_ERROR), false, false),
        }
    }

    pub fn set_time(&self, c: *mut c_void, t: f64) -> Call {
        match self {
            // SAFETY: `c` is live (Event or Continuous-Time Mode).
            Abi::V2(Api { me: Some(me), .. }) => Call::new("fmi2SetTime", unsafe { (me.set_time)(c, t) }),
            // SAFETY: as above.
            Abi::V3(Api3 { me: Some(me), .. }) => Call::new("fmi3SetTime", unsafe { (me.set_time)(c, t) }),
            _ => Call::new("SetTime", ffi::FMI2_ERROR),
        }
    }

    pub fn set_continuous_states(&self, c: *mut c_void, x: &[f64]) -> Call {
        match self {
            Abi::V2(Api { me: Some(me), .. }) => {
                // SAFETY: `x` holds nx values (the FMU's number of states).
                Call::new("fmi2SetContinuousStates", unsafe {
                    (me.set_continuous_states)(c, x.as_ptr(), x.len())
                })
            }
            Abi::V3(Api3 { me: Some(me), .. }) => {
                // SAFETY: as above.
                Call::new("fmi3SetContinuousStates", unsafe {
                    (me.set_continuous_states)(c, x.as_ptr(), x.len())
                })
            }
            _ => Call::new("SetContinuousStates", ffi::FMI2_ERROR),
        }
    }

    fn get_vector(&self, c: *mut c_void, which: Vector, out: &mut [f64]) -> Call {
        let (f, name) = match (self, which) {
            (Abi::V2(Api { me: Some(me), .. }), Vector::States) => {
                (me.get_continuous_states, "fmi2GetContinuousStates")
            }
            (Abi::V2(Api { me: Some(me), .. }), Vector::Derivatives) => (me.get_derivatives, "fmi2GetDerivatives"),
            (Abi::V2(Api { me: Some(me), .. }), Vector::Indicators) => {
                (me.get_event_indicators, "fmi2GetEventIndicators")
            }
            (Abi::V2(Api { me: Some(me), .. }), Vector::Nominals) => (
                me.get_nominals_of_continuous_states,
                "fmi2GetNominalsOfContinuousStates",
            ),
            (Abi::V3(Api3 { me: Some(me), .. }), Vector::States) => {
                (me.get_continuous_states, "fmi3GetContinuousStates")
            }
            (Abi::V3(Api3 { me: Some(me), .. }), Vector::Derivatives) => {
                (me.get_continuous_state_derivatives, "fmi3GetContinuousStateDerivatives")
            }
            (Abi::V3(Api3 { me: Some(me), .. }), Vector::Indicators) => {
                (me.get_event_indicators, "fmi3GetEventIndicators")
            }
            (Abi::V3(Api3 { me: Some(me), .. }), Vector::Nominals) => (
                me.get_nominals_of_continuous_states,
                "fmi3GetNominalsOfContinuousStates",
            ),
            _ => return Call::new("Get (model exchange)", ffi::FMI2_ERROR),
        };
        if out.is_empty() {
            return Call::new(name, ffi::FMI2_OK);
        }
        // SAFETY: `out` holds as many values as the FMU has states or
        // indicators (the caller sizes it so).
        Call::new(name, unsafe { f(c, out.as_mut_ptr(), out.len()) })
    }

    pub fn get_continuous_states(&self, c: *mut c_void, out: &mut [f64]) -> Call {
        self.get_vector(c, Vector::States, out)
    }
    pub fn get_derivatives(&self, c: *mut c_void, out: &mut [f64]) -> Call {
        self.get_vector(c, Vector::Derivatives, out)
    }
    pub fn get_event_indicators(&self, c: *mut c_void, out: &mut [f64]) -> Call {
        self.get_vector(c, Vector::Indicators, out)
    }
    pub fn get_nominals(&self, c: *mut c_void, out: &mut [f64]) -> Call {
        self.get_vector(c, Vector::Nominals, out)
    }

    /// FMI 3.0: the number of continuous states and event indicators the
    /// instance reports (they may depend on structural parameters).
    pub fn counts(&self, c: *mut c_void) -> Option<(Call, usize, usize)> {
        match self {
            Abi::V3(Api3 { me: Some(me), .. }) => {
                let (mut nx, mut nz) = (0usize, 0usize);
                // SAFETY: `c` is live; one size_t out on the stack each.
                let s1 = unsafe { (me.get_number_of_continuous_states)(c, &mut nx) };
                if !matches!(s1, ffi::FMI2_OK | ffi::FMI2_WARNING) {
                    return Some((Call::new("fmi3GetNumberOfContinuousStates", s1), 0, 0));
                }
                // SAFETY: as above.
                let s2 = unsafe { (me.get_number_of_event_indicators)(c, &mut nz) };
                Some((Call::new("fmi3GetNumberOfEventIndicators", s2), nx, nz))
            }
            _ => None,
        }
    }

    /// The FMU-state functions: get, set, free, serialized size, serialize, deserialize.
    pub fn state_fns(&self) -> StateFns {
        match self {
            Abi::V2(a) => StateFns {
                names: STATE_NAMES_2,
                get: a.get_fmu_state,
                set: a.set_fmu_state,
                free: a.free_fmu_state,
                size: a.serialized_fmu_state_size,
                serialize: a.serialize_fmu_state,
                deserialize: a.deserialize_fmu_state,
            },
            Abi::V3(a) => StateFns {
                names: STATE_NAMES_3,
                get: a.get_fmu_state,
                set: a.set_fmu_state,
                free: a.free_fmu_state,
                size: a.serialized_fmu_state_size,
                serialize: a.serialize_fmu_state,
                deserialize: a.deserialize_fmu_state,
            },
        }
    }
}

#[derive(Clone, Copy)]
enum Vector {
    States,
    Derivatives,
    Indicators,
    Nominals,
}

const STATE_NAMES_2: [&str; 6] = [
    "fmi2GetFMUstate",
    "fmi2SetFMUstate",
    "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize",
    "fmi2SerializeFMUstate",
    "fmi2DeSerializeFMUstate",
];
const STATE_NAMES_3: [&str; 6] = [
    "fmi3GetFMUState",
    "fmi3SetFMUState",
    "fmi3FreeFMUState",
    "fmi3SerializedFMUStateSize",
    "fmi3SerializeFMUState",
    "fmi3DeserializeFMUState",
];

/// The FMU-state functions of either version (same C signatures).
#[derive(Clone, Copy)]
pub(crate) struct StateFns {
    /// Their names, in the order get, set, free, size, serialize, deserialize.
    pub names: [&'static str; 6],
    pub get: Option<ffi::FnGetState>,
    pub set: Option<ffi::FnSetState>,
    pub free: Option<ffi::FnGetState>,
    pub size: Option<ffi::FnStateSize>,
    pub serialize: Option<ffi::FnSerialize>,
    pub deserialize: Option<ffi::FnDeserialize>,
}

/// A saved FMU state in either of its forms.
pub(crate) enum SavedFmuState {
    Bytes(Vec<u8>),
    Handle(Fmi2FmuState),
}

impl StateFns {
    pub fn available(&self) -> bool {
        self.get.is_some() && self.set.is_some()
    }

    /// Save the state of `c`: serialized when `serialize` and the FMU can, else a handle.
    pub fn save(&self, c: *mut c_void, serialize: bool) -> Result<SavedFmuState, Call> {
        let get = self.get.ok_or(Call::new(self.names[0], ffi::FMI2_ERROR))?;
        let mut state: Fmi2FmuState = std::ptr::null_mut();
        // SAFETY: `c` is live; a NULL state asks the FMU for a new one.
        let st = unsafe { get(c, &mut state) };
        let call = Call::new(self.names[0], st);
        if !call.ok() {
            return Err(call);
        }
        match (serialize, self.size, self.serialize, self.free) {
            (true, Some(size_fn), Some(ser), Some(free)) => {
                let mut size = 0usize;
                // SAFETY: `state` was just made by this instance.
                let st = unsafe { size_fn(c, state, &mut size) };
                let mut result = if matches!(st, ffi::FMI2_OK | ffi::FMI2_WARNING) {
                    if size > 1 << 32 {
                        Err(Call::new(self.names[3], ffi::FMI2_ERROR))
                    } else {
                        let mut bytes = vec![0u8; size];
                        // SAFETY: `bytes` has exactly `size` bytes, as the FMU asked.
                        let st = unsafe { ser(c, state, bytes.as_mut_ptr() as *mut ffi::Fmi2Byte, size) };
                        let call = Call::new(self.names[4], st);
                        if call.ok() {
                            Ok(SavedFmuState::Bytes(bytes))
                        } else {
                            Err(call)
                        }
                    }
                } else {
                    Err(Call::new(self.names[3], st))
                };
                // SAFETY: `state` belongs to this instance and is not used after.
                let st = unsafe { free(c, &mut state) };
                if result.is_ok() && !matches!(st, ffi::FMI2_OK | ffi::FMI2_WARNING) {
                    result = Err(Call::new(self.names[2], st));
                }
                result
            }
            _ => Ok(SavedFmuState::Handle(state)),
        }
    }

    /// Return `c` to a saved state.
    pub fn restore(&self, c: *mut c_void, saved: &SavedFmuState) -> Result<(), Call> {
        let set = self.set.ok_or(Call::new(self.names[1], ffi::FMI2_ERROR))?;
        match saved {
            SavedFmuState::Handle(state) => {
                // SAFETY: `state` was made by this very instance and is still owned by it.
                let st = unsafe { set(c, *state) };
                let call = Call::new(self.names[1], st);
                call.ok().then_some(()).ok_or(call)
            }
            SavedFmuState::Bytes(bytes) => {
                let de = self.deserialize.ok_or(Call::new(self.names[5], ffi::FMI2_ERROR))?;
                let free = self.free.ok_or(Call::new(self.names[2], ffi::FMI2_ERROR))?;
                let mut state: Fmi2FmuState = std::ptr::null_mut();
                // SAFETY: `bytes` came from the serializer of the same FMU (the caller checks the GUID).
                let st = unsafe { de(c, bytes.as_ptr() as *const ffi::Fmi2Byte, bytes.len(), &mut state) };
                let call = Call::new(self.names[5], st);
                if !call.ok() {
                    return Err(call);
                }
                // SAFETY: `state` was just made by this instance.
                let st = unsafe { set(c, state) };
                // SAFETY: `state` is ours and not used after.
                unsafe { free(c, &mut state) };
                let call = Call::new(self.names[1], st);
                call.ok().then_some(()).ok_or(call)
            }
        }
    }

    /// Free a handle made by [`StateFns::save`].
    pub fn free_handle(&self, c: *mut c_void, state: &mut Fmi2FmuState) {
        if let Some(free) = self.free {
            if !state.is_null() {
                // SAFETY: `state` was made by this instance and is freed once (then NULL).
                unsafe { free(c, state) };
                *state = std::ptr::null_mut();
            }
        }
    }
}
