#!/usr/bin/env python3
"""Simulate an FMU with FMPy (co-simulation) and write the result as CSV.

usage: simulate.py model.fmu --stop-time T --step H [--input in.csv]
                   [--start name=value ...] --output out.csv

Same conventions as `capsimo fmu simulate`: input CSV with a `time` column
then variable names; output CSV `time` then every output variable, one row
at t = 0 and one per communication step. Reals are written with repr() so
that they round-trip exactly.
"""
import argparse
import csv
import sys

import numpy as np
import fmpy


def main():
    p = argparse.ArgumentParser()
    p.add_argument("fmu")
    p.add_argument("--stop-time", type=float, required=True)
    p.add_argument("--step", type=float, required=True)
    p.add_argument("--input")
    p.add_argument("--start", action="append", default=[])
    p.add_argument("--output", required=True)
    a = p.parse_args()

    md = fmpy.read_model_description(a.fmu, validate=True)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]

    start_values = {}
    for s in a.start:
        name, value = s.split("=", 1)
        start_values[name] = float(value)

    signals = None
    if a.input:
        with open(a.input, newline="") as f:
            rows = list(csv.reader(f))
        names = [n.strip() for n in rows[0]]
        data = [tuple(float(x) for x in r) for r in rows[1:] if r]
        signals = np.array(data, dtype=[(n, np.float64) for n in names])

    result = fmpy.simulate_fmu(
        a.fmu,
        fmi_type="CoSimulation",
        start_time=0.0,
        stop_time=a.stop_time,
        output_interval=a.step,
        start_values=start_values,
        input=signals,
        output=outputs,
        validate=True,
    )
    with open(a.output, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time"] + outputs)
        for row in result:
            w.writerow([repr(float(row["time"]))] + [repr(float(row[n])) for n in outputs])
    return 0


if __name__ == "__main__":
    sys.exit(main())
