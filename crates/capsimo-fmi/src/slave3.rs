//! The fmi3 co-simulation entry points of an exported FMU (feature `slave`,
//! beside the fmi2 ones of `slave`: one library serves both versions). The
//! model is the same `Slave` as behind the fmi2 functions; value reference i
//! is signal i (all Float64), and value reference `signals().len()` is the
//! independent variable (time). Every function of the FMI 3.0 headers is
//! defined (FMPy loads them all); those the FMU does not support (Event Mode,
//! clocks, model exchange, serialization, derivatives) log why and return
//! fmi3Error.

use crate::ffi::{Fmi2FmuState, Fmi3LogMessage, FMI2_ERROR, FMI2_OK};
use crate::slave::{
    build_model_in, no_variables, slice, slice_mut, text, unsupported, with_slave, Logger, Mode, Slave, Snapshot,
};
use capsimo::model::Causality;
use std::ffi::{c_char, c_void, CString};
use std::panic::catch_unwind;

type Inst = *mut c_void;
type Status = i32;

#[no_mangle]
pub extern "C" fn fmi3GetVersion() -> *const c_char {
    c"3.0".as_ptr()
}

/// # Safety
/// `categories` holds `n` strings.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetDebugLogging(
    c: Inst,
    logging_on: bool,
    _n: usize,
    _categories: *const *const c_char,
) -> Status {
    with_slave(c, "fmi3SetDebugLogging", |s| {
        s.logging_on = logging_on;
        Ok(FMI2_OK)
    })
}

/// Log a failed instantiation to the importer's FMI 3.0 logger.
fn refuse(logger: Option<Fmi3LogMessage>, env: *mut c_void, msg: &str) -> Inst {
    if let Some(l) = logger {
        let cat = CString::new("logStatusError").unwrap_or_default();
        let m = CString::new(msg.replace('\0', " ")).unwrap_or_default();
        l(env, FMI2_ERROR, cat.as_ptr(), m.as_ptr());
    }
    std::ptr::null_mut()
}

/// # Safety
/// FMI calling rules: strings are NUL-terminated; the environment is the importer's.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn fmi3InstantiateCoSimulation(
    instance_name: *const c_char,
    token: *const c_char,
    resource_path: *const c_char,
    _visible: bool,
    logging_on: bool,
    event_mode_used: bool,
    _early_return_allowed: bool,
    _required: *const u32,
    _n_required: usize,
    env: *mut c_void,
    log: Option<Fmi3LogMessage>,
    _intermediate: Option<crate::ffi::Fmi3IntermediateUpdate>,
) -> Inst {
    let name = text(instance_name);
    if event_mode_used {
        return refuse(
            log,
            env,
            "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU has no Event Mode (hasEventMode=\"false\")",
        );
    }
    let dir = text(resource_path);
    let token = text(token);
    let result = catch_unwind(|| build_model_in(std::path::Path::new(&dir), &token, crate::FmiVersion::V3));
    match result {
        Ok(Ok(model)) => {
            let slave = Slave {
                model,
                instance: CString::new(name.replace('\0', " ")).unwrap_or_default(),
                logger: Logger::V3(log),
                env,
                logging_on,
                mode: Mode::Instantiated,
                start_time_s: 0.0,
                pending: Vec::new(),
            };
            if slave.logging_on {
                slave.log(FMI2_OK, "logAll", "instantiated");
            }
            Box::into_raw(Box::new(slave)) as Inst
        }
        Ok(Err(msg)) => refuse(log, env, &format!("fmi3InstantiateCoSimulation: {msg}")),
        Err(_) => refuse(log, env, "fmi3InstantiateCoSimulation: the model panicked"),
    }
}

/// # Safety
/// As for fmi3InstantiateCoSimulation.
#[no_mangle]
pub unsafe extern "C" fn fmi3InstantiateModelExchange(
    _instance_name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3LogMessage>,
) -> Inst {
    refuse(
        log,
        env,
        "fmi3InstantiateModelExchange: this FMU supports Co-Simulation only",
    )
}

/// # Safety
/// As for fmi3InstantiateCoSimulation.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn fmi3InstantiateScheduledExecution(
    _instance_name: *const c_char,
    _token: *const c_char,
    _resource_path: *const c_char,
    _visible: bool,
    _logging_on: bool,
    env: *mut c_void,
    log: Option<Fmi3LogMessage>,
    _clock_update: *const c_void,
    _lock: *const c_void,
    _unlock: *const c_void,
) -> Inst {
    refuse(
        log,
        env,
        "fmi3InstantiateScheduledExecution: this FMU supports Co-Simulation only",
    )
}

/// # Safety
/// `c` is an instance from fmi3InstantiateCoSimulation, freed once.
#[no_mangle]
pub unsafe extern "C" fn fmi3FreeInstance(c: Inst) {
    if !c.is_null() {
        // SAFETY: `c` came from Box::into_raw in the instantiate function and is freed once.
        drop(unsafe { Box::from_raw(c as *mut Slave) });
    }
}

#[no_mangle]
pub extern "C" fn fmi3EnterInitializationMode(
    c: Inst,
    _tolerance_defined: bool,
    _tolerance: f64,
    start_time: f64,
    _stop_time_defined: bool,
    _stop_time: f64,
) -> Status {
    with_slave(c, "fmi3EnterInitializationMode", |s| {
        if s.mode != Mode::Instantiated {
            return Err((FMI2_ERROR, "not in the Instantiated state".into()));
        }
        if !start_time.is_finite() {
            return Err((FMI2_ERROR, format!("startTime {start_time} is not finite")));
        }
        s.start_time_s = start_time;
        s.mode = Mode::Initialization;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi3ExitInitializationMode(c: Inst) -> Status {
    with_slave(c, "fmi3ExitInitializationMode", |s| {
        if s.mode != Mode::Initialization {
            return Err((FMI2_ERROR, "not in Initialization Mode".into()));
        }
        s.model.reset().map_err(|e| (FMI2_ERROR, format!("reset: {}", e.0)))?;
        // Parameters first: a model may read them when inputs arrive.
        let mut pending = std::mem::take(&mut s.pending);
        pending.sort_by_key(|(i, _)| s.model.signals()[*i].causality != Causality::Parameter);
        for (i, v) in &pending {
            let name = s.model.signals()[*i].name.clone();
            s.model
                .set(*i, *v)
                .map_err(|e| (FMI2_ERROR, format!("set '{name}' = {v}: {}", e.0)))?;
        }
        s.mode = Mode::Stepping;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi3EnterEventMode(c: Inst) -> Status {
    unsupported(
        c,
        "fmi3EnterEventMode",
        "this FMU has no Event Mode (hasEventMode=\"false\")",
    )
}

#[no_mangle]
pub extern "C" fn fmi3Terminate(c: Inst) -> Status {
    with_slave(c, "fmi3Terminate", |s| {
        s.mode = Mode::Terminated;
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi3Reset(c: Inst) -> Status {
    with_slave(c, "fmi3Reset", |s| {
        s.model.reset().map_err(|e| (FMI2_ERROR, format!("reset: {}", e.0)))?;
        s.pending.clear();
        s.start_time_s = 0.0;
        s.mode = Mode::Instantiated;
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `vr` holds `nvr` value references, `values` `n_values` values.
#[no_mangle]
pub unsafe extern "C" fn fmi3GetFloat64(
    c: Inst,
    vr: *const u32,
    nvr: usize,
    values: *mut f64,
    n_values: usize,
) -> Status {
    with_slave(c, "fmi3GetFloat64", |s| {
        if n_values != nvr {
            return Err((FMI2_ERROR, format!("{nvr} scalar variables but nValues = {n_values}")));
        }
        // SAFETY: FMI guarantees `nvr` references and `n_values` values.
        let (vr, out) = unsafe { (slice(vr, nvr)?, slice_mut(values, n_values)?) };
        let n = s.model.signals().len();
        for (r, o) in vr.iter().zip(out.iter_mut()) {
            if *r as usize == n {
                *o = s.now_s();
                continue;
            }
            let i = s.signal(*r)?;
            *o = s
                .model
                .get(i)
                .map_err(|e| (FMI2_ERROR, format!("get '{}': {}", s.model.signals()[i].name, e.0)))?;
        }
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `vr` holds `nvr` value references, `values` `n_values` values.
#[no_mangle]
pub unsafe extern "C" fn fmi3SetFloat64(
    c: Inst,
    vr: *const u32,
    nvr: usize,
    values: *const f64,
    n_values: usize,
) -> Status {
    with_slave(c, "fmi3SetFloat64", |s| {
        if n_values != nvr {
            return Err((FMI2_ERROR, format!("{nvr} scalar variables but nValues = {n_values}")));
        }
        // SAFETY: as above.
        let (vr, vals) = unsafe { (slice(vr, nvr)?, slice(values, n_values)?) };
        for (r, v) in vr.iter().zip(vals) {
            s.set_real(*r, *v)?;
        }
        Ok(FMI2_OK)
    })
}

macro_rules! no_vars3 {
    ($get:ident, $set:ident, $t:ty, $kind:literal) => {
        #[no_mangle]
        pub extern "C" fn $get(c: Inst, _vr: *const u32, nvr: usize, _v: *mut $t, _n: usize) -> Status {
            no_variables(c, stringify!($get), nvr, $kind)
        }
        #[no_mangle]
        pub extern "C" fn $set(c: Inst, _vr: *const u32, nvr: usize, _v: *const $t, _n: usize) -> Status {
            no_variables(c, stringify!($set), nvr, $kind)
        }
    };
}

no_vars3!(fmi3GetFloat32, fmi3SetFloat32, f32, "Float32");
no_vars3!(fmi3GetInt8, fmi3SetInt8, i8, "Int8");
no_vars3!(fmi3GetUInt8, fmi3SetUInt8, u8, "UInt8");
no_vars3!(fmi3GetInt16, fmi3SetInt16, i16, "Int16");
no_vars3!(fmi3GetUInt16, fmi3SetUInt16, u16, "UInt16");
no_vars3!(fmi3GetInt32, fmi3SetInt32, i32, "Int32");
no_vars3!(fmi3GetUInt32, fmi3SetUInt32, u32, "UInt32");
no_vars3!(fmi3GetInt64, fmi3SetInt64, i64, "Int64");
no_vars3!(fmi3GetUInt64, fmi3SetUInt64, u64, "UInt64");
no_vars3!(fmi3GetBoolean, fmi3SetBoolean, bool, "Boolean");
no_vars3!(fmi3GetString, fmi3SetString, *const c_char, "String");

#[no_mangle]
pub extern "C" fn fmi3GetBinary(
    c: Inst,
    _vr: *const u32,
    nvr: usize,
    _sizes: *mut usize,
    _v: *mut *const u8,
    _n: usize,
) -> Status {
    no_variables(c, "fmi3GetBinary", nvr, "Binary")
}

#[no_mangle]
pub extern "C" fn fmi3SetBinary(
    c: Inst,
    _vr: *const u32,
    nvr: usize,
    _sizes: *const usize,
    _v: *const *const u8,
    _n: usize,
) -> Status {
    no_variables(c, "fmi3SetBinary", nvr, "Binary")
}

#[no_mangle]
pub extern "C" fn fmi3GetClock(c: Inst, _vr: *const u32, nvr: usize, _v: *mut bool) -> Status {
    no_variables(c, "fmi3GetClock", nvr, "Clock")
}

#[no_mangle]
pub extern "C" fn fmi3SetClock(c: Inst, _vr: *const u32, nvr: usize, _v: *const bool) -> Status {
    no_variables(c, "fmi3SetClock", nvr, "Clock")
}

#[no_mangle]
pub extern "C" fn fmi3GetNumberOfVariableDependencies(c: Inst, _vr: u32, _n: *mut usize) -> Status {
    unsupported(c, "fmi3GetNumberOfVariableDependencies", "no dependency information")
}

#[no_mangle]
pub extern "C" fn fmi3GetVariableDependencies(
    c: Inst,
    _dependent: u32,
    _ei: *mut usize,
    _ind: *mut u32,
    _eii: *mut usize,
    _kinds: *mut i32,
    _n: usize,
) -> Status {
    unsupported(c, "fmi3GetVariableDependencies", "no dependency information")
}

/// # Safety
/// `state` points to a state slot (NULL or a state we made).
#[no_mangle]
pub unsafe extern "C" fn fmi3GetFMUState(c: Inst, state: *mut Fmi2FmuState) -> Status {
    with_slave(c, "fmi3GetFMUState", |s| {
        if state.is_null() {
            return Err((FMI2_ERROR, "NULL state pointer".into()));
        }
        let saved = s
            .model
            .save_state()
            .map_err(|e| (FMI2_ERROR, format!("save_state: {}", e.0)))?;
        let snap = Snapshot {
            saved,
            mode: s.mode,
            start_time_s: s.start_time_s,
        };
        // SAFETY: `state` is a valid slot; a non-NULL value in it is a
        // Snapshot we boxed earlier, which FMI lets us overwrite.
        unsafe {
            let old = *state;
            if !old.is_null() {
                drop(Box::from_raw(old as *mut Snapshot));
            }
            *state = Box::into_raw(Box::new(snap)) as Fmi2FmuState;
        }
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi3SetFMUState(c: Inst, state: Fmi2FmuState) -> Status {
    with_slave(c, "fmi3SetFMUState", |s| {
        if state.is_null() {
            return Err((FMI2_ERROR, "NULL state".into()));
        }
        // SAFETY: a non-NULL state handed back to us is a Snapshot from fmi3GetFMUState.
        let snap = unsafe { &*(state as *const Snapshot) };
        s.model
            .restore_state(&snap.saved)
            .map_err(|e| (FMI2_ERROR, format!("restore_state: {}", e.0)))?;
        s.mode = snap.mode;
        s.start_time_s = snap.start_time_s;
        Ok(FMI2_OK)
    })
}

/// # Safety
/// `state` points to a state slot holding NULL or a state we made.
#[no_mangle]
pub unsafe extern "C" fn fmi3FreeFMUState(c: Inst, state: *mut Fmi2FmuState) -> Status {
    with_slave(c, "fmi3FreeFMUState", |_| {
        if !state.is_null() {
            // SAFETY: the slot holds NULL or a Snapshot we boxed; freed once and cleared.
            unsafe {
                let p = *state;
                if !p.is_null() {
                    drop(Box::from_raw(p as *mut Snapshot));
                }
                *state = std::ptr::null_mut();
            }
        }
        Ok(FMI2_OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi3SerializedFMUStateSize(c: Inst, _s: Fmi2FmuState, _n: *mut usize) -> Status {
    unsupported(c, "fmi3SerializedFMUStateSize", "canSerializeFMUState is false")
}

#[no_mangle]
pub extern "C" fn fmi3SerializeFMUState(c: Inst, _s: Fmi2FmuState, _b: *mut u8, _n: usize) -> Status {
    unsupported(c, "fmi3SerializeFMUState", "canSerializeFMUState is false")
}

#[no_mangle]
pub extern "C" fn fmi3DeserializeFMUState(c: Inst, _b: *const u8, _n: usize, _s: *mut Fmi2FmuState) -> Status {
    unsupported(c, "fmi3DeserializeFMUState", "canSerializeFMUState is false")
}

#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub extern "C" fn fmi3GetDirectionalDerivative(
    c: Inst,
    _u: *const u32,
    _nu: usize,
    _k: *const u32,
    _nk: usize,
    _seed: *const f64,
    _ns: usize,
    _out: *mut f64,
    _no: usize,
) -> Status {
    unsupported(
        c,
        "fmi3GetDirectionalDerivative",
        "providesDirectionalDerivatives is false",
    )
}

#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub extern "C" fn fmi3GetAdjointDerivative(
    c: Inst,
    _u: *const u32,
    _nu: usize,
    _k: *const u32,
    _nk: usize,
    _seed: *const f64,
    _ns: usize,
    _out: *mut f64,
    _no: usize,
) -> Status {
    unsupported(c, "fmi3GetAdjointDerivative", "providesAdjointDerivatives is false")
}

#[no_mangle]
pub extern "C" fn fmi3EnterConfigurationMode(c: Inst) -> Status {
    unsupported(c, "fmi3EnterConfigurationMode", "no structural parameters")
}

#[no_mangle]
pub extern "C" fn fmi3ExitConfigurationMode(c: Inst) -> Status {
    unsupported(c, "fmi3ExitConfigurationMode", "no structural parameters")
}

macro_rules! no_clocks {
    ($($name:ident ( $($arg:ty),* );)*) => {
        $(
            #[no_mangle]
            pub extern "C" fn $name(c: Inst, $(_: $arg),*) -> Status {
                unsupported(c, stringify!($name), "this FMU has no clocks")
            }
        )*
    };
}

no_clocks! {
    fmi3GetIntervalDecimal(*const u32, usize, *mut f64, *mut i32);
    fmi3GetIntervalFraction(*const u32, usize, *mut u64, *mut u64, *mut i32);
    fmi3GetShiftDecimal(*const u32, usize, *mut f64);
    fmi3GetShiftFraction(*const u32, usize, *mut u64, *mut u64);
    fmi3SetIntervalDecimal(*const u32, usize, *const f64);
    fmi3SetIntervalFraction(*const u32, usize, *const u64, *const u64);
    fmi3SetShiftDecimal(*const u32, usize, *const f64);
    fmi3SetShiftFraction(*const u32, usize, *const u64, *const u64);
    fmi3ActivateModelPartition(u32, f64);
}

#[no_mangle]
pub extern "C" fn fmi3EvaluateDiscreteStates(c: Inst) -> Status {
    unsupported(c, "fmi3EvaluateDiscreteStates", "this FMU has no Event Mode")
}

#[no_mangle]
pub extern "C" fn fmi3UpdateDiscreteStates(
    c: Inst,
    _discrete_states_need_update: *mut bool,
    _terminate_simulation: *mut bool,
    _nominals_changed: *mut bool,
    _values_changed: *mut bool,
    _next_event_time_defined: *mut bool,
    _next_event_time: *mut f64,
) -> Status {
    unsupported(c, "fmi3UpdateDiscreteStates", "this FMU has no Event Mode")
}

macro_rules! no_me {
    ($($name:ident ( $($arg:ty),* );)*) => {
        $(
            #[no_mangle]
            pub extern "C" fn $name(c: Inst, $(_: $arg),*) -> Status {
                unsupported(c, stringify!($name), "this FMU supports Co-Simulation only")
            }
        )*
    };
}

no_me! {
    fmi3EnterContinuousTimeMode();
    fmi3CompletedIntegratorStep(bool, *mut bool, *mut bool);
    fmi3SetTime(f64);
    fmi3SetContinuousStates(*const f64, usize);
    fmi3GetContinuousStateDerivatives(*mut f64, usize);
    fmi3GetEventIndicators(*mut f64, usize);
    fmi3GetContinuousStates(*mut f64, usize);
    fmi3GetNominalsOfContinuousStates(*mut f64, usize);
    fmi3GetNumberOfEventIndicators(*mut usize);
    fmi3GetNumberOfContinuousStates(*mut usize);
}

#[no_mangle]
pub extern "C" fn fmi3EnterStepMode(c: Inst) -> Status {
    unsupported(c, "fmi3EnterStepMode", "this FMU has no Event Mode")
}

#[no_mangle]
pub extern "C" fn fmi3GetOutputDerivatives(
    c: Inst,
    _vr: *const u32,
    _n: usize,
    _orders: *const i32,
    _v: *mut f64,
    _nv: usize,
) -> Status {
    unsupported(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0")
}

/// # Safety
/// The output pointers are valid (FMI calling rules).
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn fmi3DoStep(
    c: Inst,
    current_communication_point: f64,
    communication_step_size: f64,
    _no_set_prior: bool,
    event_handling_needed: *mut bool,
    terminate_simulation: *mut bool,
    early_return: *mut bool,
    last_successful_time: *mut f64,
) -> Status {
    let st = with_slave(c, "fmi3DoStep", |s| {
        let t = current_communication_point;
        let h = communication_step_size;
        if s.mode != Mode::Stepping {
            return Err((FMI2_ERROR, format!("at t = {t} s: not in Step Mode")));
        }
        if !(h.is_finite() && h > 0.0) {
            return Err((FMI2_ERROR, format!("at t = {t} s: step size {h} must be positive")));
        }
        let now = s.now_s();
        if (t - now).abs() > 1e-9 * (1.0 + now.abs()) + 1e-6 * h {
            return Err((
                FMI2_ERROR,
                format!("communication point {t} s does not match the FMU time {now} s"),
            ));
        }
        s.model
            .step(h)
            .map_err(|e| (FMI2_ERROR, format!("step at t = {t} s over {h} s: {}", e.0)))?;
        Ok(FMI2_OK)
    });
    // SAFETY: FMI passes valid pointers for the four outputs (NULL ones are skipped).
    unsafe {
        for p in [event_handling_needed, terminate_simulation, early_return] {
            if !p.is_null() {
                *p = false;
            }
        }
        if !last_successful_time.is_null() {
            *last_successful_time = current_communication_point + communication_step_size;
        }
    }
    st
}
