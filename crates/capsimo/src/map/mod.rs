//! Quasi-static maps: regular N-d grids, lookup tables with linear
//! interpolation (MATLAB `interpn` semantics), load limits (paper 19a–19b),
//! the bundle of tables of a powertrain, their file formats and the cache key.
//!
//! # Data model
//!
//! * [`Axis`]: named, unit-carrying, strictly increasing breakpoints; continuous
//!   (interpolated) or discrete (gear: matched exactly, never interpolated).
//! * [`Grid`]: tensor product of 1..=[`MAX_DIMS`] axes, row-major (last axis fastest).
//! * [`GridMap`]: every output at every grid point; **NaN = outside the
//!   operating region** (never 0). [`GridMap::interp`] returns `None` when the
//!   query is out of range, misses a discrete breakpoint, or needs (weight > 0)
//!   a NaN corner; `interp_into` does all outputs at once, allocation-free.
//! * [`ForceLimits`]: min/max of the load axis per point of the leading axes,
//!   e.g. F_min/F_max(gear, v_w) for f_ICE(γ, v_w, F) and f_EM(γ, v_w, F, soc).
//! * [`QuasiStaticMap`] = map + limits + [`MapMeta`] (kind, model identity,
//!   provenance); [`MapSet`] = the tables of one powertrain by kind
//!   (`f_ice`, `f_em`; combined: `f_ice`, `f_em1`, `f_em2`, `f_trn`, see [`names`]).
//!
//! # File formats
//!
//! Full description: `crates/capsimo/src/map/FORMAT.md`. In short:
//!
//! * **native JSON** ([`write_json`]/[`read_json`]): `{"format":"capsimo-map","version":1,
//!   "meta":…, "axes":[…], "outputs":[{"name","unit","values":[…row-major…]}], "limits":…}`;
//!   NaN as `null`; floats shortest-round-trip, so save/load is bit-exact.
//! * **MATLAB Level 5 MAT-file** ([`write_mat`]/[`read_mat`]): axes as column
//!   vectors, each output an N-d double array (`size = [n_1 … n_N]`, NaN
//!   outside) ready for `interpn(gear, v_w, f_w, mdot_f, …)`, names and units as
//!   char matrices, the metadata as JSON text.
//! * **NumPy .npz** ([`write_npz`]/[`read_npz`]): a zip of `.npy` v1.0 arrays
//!   with the same variables (C order, `<f8`), for `scipy.interpolate.RegularGridInterpolator`.
//! * **long-format CSV** ([`write_csv`]/[`read_csv`]): one row per grid point;
//!   axis columns `name_unit`, then output columns; NaN outside. The reader
//!   rebuilds the grid from the unique axis values and rejects ragged,
//!   duplicate or missing points naming file and line.
//!
//! # Cache
//!
//! [`cache_key`] hashes (sha256) a canonical serialization of the model
//! identity and whatever else shapes the maps (parameters, grid spec);
//! [`MapCache`] lays out `<cache_dir>/<key>/<kind>.json`.

mod axis;
mod cache;
mod csv_long;
mod grid;
mod limits;
mod mat;
mod native;
mod npz;
mod set;
mod study_io;
mod vars;

pub use axis::{Axis, DISCRETE_MATCH_RTOL};
pub use cache::{cache_key, canonical_json, MapCache};
pub use csv_long::{read_csv, read_csv_str, write_csv, write_csv_string, CsvLayout};
pub use grid::{Grid, GridMap, GridPoint, GridPoints, OutputInfo, MAX_DIMS, MAX_POINTS};
pub use limits::ForceLimits;
pub use mat::{read_mat, read_mat_bytes, write_mat, write_mat_bytes};
pub use native::{from_json_str, read_json, to_json_string, write_json, NATIVE_FORMAT, NATIVE_VERSION};
pub use npz::{read_npz, read_npz_bytes, write_npz, write_npz_bytes};
pub use set::{names, MapMeta, MapSet, Provenance, QuasiStaticMap};
pub use study_io::read_for_study;
