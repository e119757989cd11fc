#!/usr/bin/env python3
"""Simulate an FMU with FMPy (co-simulation) and write the result.

usage: simulate.py model.fmu [--start-time T0] [--stop-time T] [--step H]
                   [--input in.csv] [--start name=value ...]
                   [--variables a,b,...] [--final a,b,...]
                   [--early-return] [--event-mode]
                   [--me [--relative-tolerance R]]
                   (--output out.csv | --raw out.f64)

Same conventions as `capsimo fmu simulate`: input CSV with a `time` column
then variable names (a time given twice is a jump); output `time` then every
output variable (or --variables, in that order), one row at the start time and
one per communication step. Times, stop and step left out are FMPy's defaults
(the DefaultExperiment). CSV: reals with repr() so that they round-trip
exactly, integers as integers, booleans as true/false. --raw writes the same
table as little-endian float64, row after row (fast for long runs).
--variables '' records no variable (only the time: FMPy's loop at its
fastest); --final then writes `name,value` of the given variables at the end
of the run (read from the instance FMPy stepped) to stdout. The wall time of
FMPy's simulate_fmu goes to stderr. A start value with spaces is an array
("1 2 3"). --early-return and --event-mode are FMPy's early_return_allowed
and use_event_mode (FMI 3.0 co-simulation); --me runs the Model Exchange
interface with FMPy's CVode (relative tolerance --relative-tolerance).
"""
import argparse
import csv
import sys
import time

import numpy as np
import fmpy


def main():
    p = argparse.ArgumentParser()
    p.add_argument("fmu")
    p.add_argument("--start-time", type=float)
    p.add_argument("--stop-time", type=float)
    p.add_argument("--step", type=float)
    p.add_argument("--input")
    p.add_argument("--start", action="append", default=[])
    p.add_argument("--variables")
    p.add_argument("--final")
    p.add_argument("--output")
    p.add_argument("--raw")
    p.add_argument("--early-return", action="store_true")
    p.add_argument("--event-mode", action="store_true")
    p.add_argument("--me", action="store_true")
    p.add_argument("--relative-tolerance", type=float)
    a = p.parse_args()
    fmi_type = "ModelExchange" if a.me else "CoSimulation"

    md = fmpy.read_model_description(a.fmu, validate=True)
    if a.variables is not None:
        outputs = [n for n in a.variables.split(",") if n]
    else:
        outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    types = {v.name: v.type for v in md.modelVariables}

    start_values = {}
    for s in a.start:
        name, value = s.split("=", 1)
        start_values[name] = value if " " in value.strip() else float(value)

    signals = None
    if a.input:
        with open(a.input, newline="") as f:
            rows = list(csv.reader(f))
        names = [n.strip() for n in rows[0]]
        data = [tuple(float(x) for x in r) for r in rows[1:] if r]
        signals = np.array(data, dtype=[(n, np.float64) for n in names])

    instance = None
    if a.final:
        unzipdir = fmpy.extract(a.fmu)
        instance = fmpy.instantiate_fmu(unzipdir, md, fmi_type=fmi_type,
                                        early_return_allowed=a.early_return, event_mode_used=a.event_mode)
    t = time.perf_counter()
    result = fmpy.simulate_fmu(
        a.fmu,
        fmu_instance=instance,
        terminate=instance is None,
        fmi_type=fmi_type,
        early_return_allowed=a.early_return,
        use_event_mode=a.event_mode,
        relative_tolerance=a.relative_tolerance,
        start_time=a.start_time,
        stop_time=a.stop_time,
        output_interval=a.step,
        start_values=start_values,
        input=signals,
        output=outputs,
        validate=True,
    )
    print(f"FMPy simulate_fmu: {len(result)} rows in {time.perf_counter() - t:.2f} s", file=sys.stderr)
    if instance is not None:
        by_name = {v.name: v for v in md.modelVariables}
        for name in a.final.split(","):
            v = by_name[name]
            if v.type in ("Real", "Float64"):
                get = instance.getReal if md.fmiVersion == "2.0" else instance.getFloat64
                value = repr(float(get([v.valueReference])[0]))
            elif v.type == "Boolean":
                value = "true" if instance.getBoolean([v.valueReference])[0] else "false"
            else:
                value = str(int(instance.getInteger([v.valueReference])[0]))
            print(f"{name},{value}")
        instance.terminate()
        instance.freeInstance()
    if a.raw:
        table = np.column_stack([result["time"]] + [result[n].astype(np.float64) for n in outputs])
        table.astype("<f8").tofile(a.raw)
    if a.output:
        def text(name, value):
            kind = types[name]
            if kind == "Boolean":
                return "true" if value else "false"
            if kind in ("Integer", "Enumeration"):
                return str(int(value))
            return repr(float(value))

        with open(a.output, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["time"] + outputs)
            for row in result:
                w.writerow([repr(float(row["time"]))] + [text(n, row[n]) for n in outputs])
    return 0


if __name__ == "__main__":
    sys.exit(main())
