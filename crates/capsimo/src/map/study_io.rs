//! Reading a map that a study gives from elsewhere: the format from the file
//! extension, the kind checked, and the physical plausibility of its axes and
//! outputs checked ([`QuasiStaticMap::check_plausible`]), so that a map in the
//! wrong units or with absurd values is refused with the file named.

use std::path::Path;

use super::{names, read_csv, read_json, read_mat, read_npz, CsvLayout, MapMeta, QuasiStaticMap};
use crate::{Error, Result};

/// Reads the map of `kind` (`f_ice`, `f_em`, `f_aux`) from `path`: native `.json`,
/// `.mat`, `.npz` or long-format `.csv` (axes gear, v_w, f_w [, soc], or gear, v_w,
/// soc for f_aux; the force limits of f_ice and f_em then follow from the region),
/// and checks it.
pub fn read_for_study(path: &Path, kind: &str) -> Result<QuasiStaticMap> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let perr = |message: String| Error::Parse {
        file: path.to_path_buf(),
        line: 0,
        message,
    };
    let q = match ext.as_str() {
        "json" => read_json(path)?,
        "mat" => read_mat(path)?,
        "npz" => read_npz(path)?,
        "csv" => {
            let n_axes = if kind == names::F_EM { 4 } else { 3 };
            let layout = CsvLayout {
                n_axes,
                discrete: vec![names::GEAR.to_string()],
            };
            let map = read_csv(path, &layout)?;
            let meta = MapMeta::new(kind, None, path.display().to_string());
            if kind == names::F_AUX {
                // (gear, v_w, soc): no load axis, no limits
                QuasiStaticMap::new(meta, map)
            } else {
                QuasiStaticMap::with_region_limits(meta, map, 2).map_err(|e| perr(e.to_string()))?
            }
        }
        _ => {
            return Err(perr(
                "unknown map format (use the native .json, the long-format .csv, .mat or .npz)".to_string(),
            ))
        }
    };
    if q.meta.kind != kind {
        return Err(perr(format!(
            "this file holds the map '{}', but it is given as {kind}",
            crate::error::quote(&q.meta.kind)
        )));
    }
    q.check_plausible().map_err(|e| perr(e.to_string()))?;
    Ok(q)
}

