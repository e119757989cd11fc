"""Runs FASTSim 3.1.0's 2012 Ford Fusion (its vehicle database file 2012_Ford_Fusion.yaml)
over the cycles given on stdin and prints what the capsimo cross-check compares, as JSON.

stdin:  {"cycles": [{"name": ..., "time_s": [...], "speed_mps": [...]}, ...]}
stdout: {"fastsim_version": ..., "vehicle": {...}, "cycles": {name: {...}}}

Energies in J. FASTSim's energy_brake_joules is minus its transmission's output energy
(pwr_brake sums to -sum(max(P_tractive, 0) dt)), not the braking: the braking here is the
tractive power's negative part, -sum(min(P_tractive, 0) dt), and FASTSim's figure is passed on
as brake_reported_j. The drag check divides FASTSim's drag energy by 1/2 rho c_d A sum(v_avg^3 dt)
with rho its own air-density parameter and v_avg the step-average achieved speed (the speed
its drag power uses): a ratio of 1 would mean FASTSim applies the density it reports.
"""
import json
import sys

import fastsim as fsim
import numpy as np


def run(veh, name, t, v):
    cyc = fsim.Cycle.from_dict({"time_seconds": t, "speed_meters_per_second": v})
    params = fsim.SimParams.default().to_dict()
    # the Fusion cannot follow every US06 acceleration (FASTSim's power ramp): let it miss
    params["trace_miss_opts"] = "Allow"
    sd = fsim.SimDrive(veh, cyc, fsim.SimParams.from_dict(params))
    sd.run()
    d = sd.to_dict()
    st = d["veh"]["state"]
    fc = d["veh"]["pt_type"]["Conv"]["fc"]["state"]
    h = d["veh"]["history"]
    ch = d["veh"]["chassis"]
    va = np.array(h["speed_ach_meters_per_second"])
    rho = np.array(h["air_density_kilograms_per_cubic_meter"])[1:]
    dt = np.diff(np.array(t))
    v_avg = 0.5 * (va[1:] + va[:-1])
    p_trac = np.array(h["pwr_tractive_watts"])[1:]
    fc_h = d["veh"]["pt_type"]["Conv"]["fc"]["history"]
    p_fuel = np.array(fc_h["pwr_fuel_watts"])[1:]
    vv = np.array(v)
    standing = (vv[1:] == 0.0) & (vv[:-1] == 0.0)
    drag_nominal = float(np.sum(0.5 * rho * ch["drag_coef"] * ch["frontal_area_square_meters"] * v_avg**3 * dt))
    return {
        "fuel_j": fc["energy_fuel_joules"],
        "engine_out_j": fc["energy_prop_joules"] + fc["energy_aux_joules"],
        "distance_m": st["dist_meters"],
        "drag_j": st["energy_drag_joules"],
        "rolling_j": st["energy_rr_joules"],
        "brake_j": -float(np.sum(np.minimum(p_trac, 0.0) * dt)),
        "brake_reported_j": -st["energy_brake_joules"],
        "tractive_positive_j": float(np.sum(np.maximum(p_trac, 0.0) * dt)),
        "standing_fuel_j": float(np.sum(p_fuel[standing] * dt[standing])),
        "tractive_j": st["energy_tractive_joules"],
        "aux_j": st["energy_aux_joules"],
        "air_density_param_kg_m3": float(np.max(rho)),
        "drag_over_nominal": st["energy_drag_joules"] / drag_nominal,
        "max_trace_miss_mps": float(np.max(np.abs(va - np.array(v)))),
    }


def main():
    req = json.load(sys.stdin)
    veh = fsim.Vehicle.from_resource("2012_Ford_Fusion.yaml")
    vd = veh.to_dict()
    conv = vd["pt_type"]["Conv"]
    out = {
        "fastsim_version": fsim.__version__,
        "vehicle": {
            "mass_kg": vd["mass_kilograms"],
            "drag_coef": vd["chassis"]["drag_coef"],
            "frontal_area_m2": vd["chassis"]["frontal_area_square_meters"],
            "wheel_rr_coef": vd["chassis"]["wheel_rr_coef"],
            "wheel_radius_m": vd["chassis"]["wheel_radius_meters"],
            "wheel_inertia_kg_m2_per_wheel": vd["chassis"]["wheel_inertia_kilogram_square_meters"],
            "num_wheels": vd["chassis"]["num_wheels"],
            "aux_w": vd["pwr_aux_base_watts"],
            "engine_peak_w": conv["fc"]["pwr_out_max_watts"],
            "engine_idle_fuel_w": conv["fc"]["pwr_idle_fuel_watts"],
            "transmission_eff": conv["transmission"]["eff_interp"],
            "fuel_specific_energy_j_kg": conv["fs"]["specific_energy_joules_per_kilogram"],
            "dfco_enabled": conv["dfco_cntrl"]["dfco_enabled"],
        },
        "cycles": {c["name"]: run(veh, c["name"], c["time_s"], c["speed_mps"]) for c in req["cycles"]},
    }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
