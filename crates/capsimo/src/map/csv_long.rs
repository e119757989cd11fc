//! Long-format CSV for maps: one row per grid point, axis columns first, then
//! output columns, each header cell `name_unit`. The reader rebuilds the grid
//! from the unique axis values, so maps made elsewhere (spreadsheets, other
//! tools) can be brought in; it rejects ragged, duplicate and missing points.

use std::path::Path;

use super::axis::Axis;
use super::grid::{Grid, GridMap, OutputInfo};
use super::set::names;
use crate::error::quote;
use crate::io::write_atomic_with;
use crate::{plausible, Error, Result};

/// Which columns of a long-format CSV are axes.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CsvLayout {
    /// Number of leading columns that are axes (≥ 1); the rest are outputs.
    pub n_axes: usize,
    /// Names of the axes that are discrete (matched exactly), e.g. `["gear"]`.
    pub discrete: Vec<String>,
}

impl CsvLayout {
    /// The layout of a map as [`write_csv`] writes it.
    pub fn of(map: &GridMap) -> Self {
        CsvLayout {
            n_axes: map.axes().len(),
            discrete: map
                .axes()
                .iter()
                .filter(|a| a.is_discrete())
                .map(|a| a.name().to_string())
                .collect(),
        }
    }
}

fn header_cell(what: &str, name: &str, unit: &str) -> Result<String> {
    if unit.contains('_') {
        return Err(Error::config(
            "map",
            format!("{what} '{name}'.unit"),
            format!("unit '{unit}' contains '_', which the CSV header `name_unit` cannot carry"),
        ));
    }
    Ok(format!("{name}_{unit}"))
}

/// Shortest text that parses back to the same f64 (`NaN` for NaN).
fn fmt_f64(v: f64) -> String {
    format!("{v:?}")
}

/// The map as long-format CSV text (rows in grid order, last axis fastest).
pub fn write_csv_string(map: &GridMap) -> Result<String> {
    let mut header = Vec::new();
    for a in map.axes() {
        header.push(header_cell("axis", a.name(), a.unit())?);
    }
    for o in map.outputs() {
        header.push(header_cell("output", &o.name, &o.unit)?);
    }
    let mut w = csv::WriterBuilder::new().from_writer(Vec::new());
    let werr = |e: csv::Error| Error::Serialize {
        what: "CSV".into(),
        message: e.to_string(),
    };
    w.write_record(&header).map_err(werr)?;
    let nd = map.axes().len();
    let mut x = vec![0.0; nd];
    let mut row: Vec<String> = Vec::with_capacity(nd + map.n_outputs());
    for p in 0..map.grid().len() {
        map.grid().coords(p, &mut x);
        row.clear();
        row.extend(x.iter().map(|&v| fmt_f64(v)));
        if let Some(vals) = map.point_values(p) {
            row.extend(vals.iter().map(|&v| fmt_f64(v)));
        }
        w.write_record(&row).map_err(werr)?;
    }
    let bytes = w.into_inner().map_err(|e| Error::Serialize {
        what: "CSV".into(),
        message: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| Error::Serialize {
        what: "CSV (not UTF-8)".into(),
        message: e.to_string(),
    })
}

/// Writes the map as long-format CSV to `path` (atomically, streamed: a map of
/// millions of points is never held as one string).
pub fn write_csv(map: &GridMap, path: &Path) -> Result<()> {
    let mut header = Vec::new();
    for a in map.axes() {
        header.push(header_cell("axis", a.name(), a.unit())?);
    }
    for o in map.outputs() {
        header.push(header_cell("output", &o.name, &o.unit)?);
    }
    write_atomic_with(path, |out| {
        let mut w = csv::WriterBuilder::new().from_writer(out);
        w.write_record(&header)?;
        let nd = map.axes().len();
        let mut x = vec![0.0; nd];
        let mut row: Vec<String> = Vec::with_capacity(nd + map.n_outputs());
        for p in 0..map.grid().len() {
            map.grid().coords(p, &mut x);
            row.clear();
            row.extend(x.iter().map(|&v| fmt_f64(v)));
            if let Some(vals) = map.point_values(p) {
                row.extend(vals.iter().map(|&v| fmt_f64(v)));
            }
            w.write_record(&row)?;
        }
        w.flush()
    })
}

/// Reads a long-format CSV map file.
pub fn read_csv(path: &Path, layout: &CsvLayout) -> Result<GridMap> {
    let text = crate::io::read_text(path, "map")?;
    read_csv_str(&text, path, layout)
}

/// Splits a header cell `name_unit` at its last `_` (no `_`: empty unit).
fn split_header(cell: &str) -> (String, String) {
    match cell.rfind('_') {
        Some(i) => (cell[..i].trim().to_string(), cell[i + 1..].trim().to_string()),
        None => (cell.trim().to_string(), String::new()),
    }
}

/// Parses long-format CSV text; `file` names the source in errors.
///
/// Rules: lines starting with `#` are comments; fields are trimmed; the first
/// non-comment line is the header, and its separator (`,`, or else `;` or tab
/// if the header has no comma, as spreadsheets in some locales write) is used
/// for the whole file; numbers use a decimal point; axis values must be finite numbers; output
/// values are numbers, or `NaN`/`nan`/empty for "outside the region"
/// (infinities are rejected). Every combination of the unique axis values must
/// appear exactly once.
pub fn read_csv_str(text: &str, file: &Path, layout: &CsvLayout) -> Result<GridMap> {
    let perr = |line: usize, message: String| Error::Parse {
        file: file.to_path_buf(),
        line,
        message,
    };
    let header_text = text
        .lines()
        .find(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty());
    let delimiter = match header_text {
        Some(h) if !h.contains(',') && h.contains(';') => b';',
        Some(h) if !h.contains(',') && h.contains('\t') => b'\t',
        _ => b',',
    };
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(delimiter)
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut records = rdr.records();
    let line_of = |r: &csv::StringRecord| r.position().map_or(0, |p| p.line() as usize);
    let header = match records.next() {
        Some(Ok(h)) => h,
        Some(Err(e)) => return Err(perr(e.position().map_or(0, |p| p.line() as usize), e.to_string())),
        None => return Err(perr(1, "empty file: expected a header line".into())),
    };
    let header_line = line_of(&header);
    let n_cols = header.len();
    if layout.n_axes == 0 || layout.n_axes >= n_cols {
        return Err(perr(
            header_line,
            format!(
                "{} axis columns requested, but the header has {n_cols} columns (need at least one axis and one output)",
                layout.n_axes
            ),
        ));
    }
    let cols: Vec<(String, String)> = header.iter().map(split_header).collect();
    for (i, (name, _)) in cols.iter().enumerate() {
        if name.is_empty() {
            return Err(perr(header_line, format!("column {} has an empty name", i + 1)));
        }
        if name.chars().count() > crate::error::QUOTE_MAX_CHARS {
            return Err(perr(
                header_line,
                format!("column {}: '{}' is not a column name", i + 1, quote(name)),
            ));
        }
        if cols[..i].iter().any(|(n, _)| n == name) {
            return Err(perr(
                header_line,
                format!("column {}: name '{}' appears twice", i + 1, quote(name)),
            ));
        }
        plausible::check_unit(name, &cols[i].1).map_err(|m| perr(header_line, format!("column {}: {m}", i + 1)))?;
    }
    for d in &layout.discrete {
        if !cols[..layout.n_axes].iter().any(|(n, _)| n == d) {
            return Err(perr(
                header_line,
                format!("discrete axis '{d}' is not one of the axis columns"),
            ));
        }
    }
    let nd = layout.n_axes;
    let n_out = n_cols - nd;
    // Where the point check of plausible::check_point applies: speed and force axes.
    let col_of = |n: &str| cols[..nd].iter().position(|(c, _)| c == n);
    let (v_col, f_col) = (col_of(names::SPEED), col_of(names::FORCE));
    // Rows: axis coordinates and output values, with their line numbers.
    let mut coords: Vec<f64> = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    let mut lines: Vec<usize> = Vec::new();
    for rec in records {
        let rec = rec.map_err(|e| perr(e.position().map_or(0, |p| p.line() as usize), e.to_string()))?;
        let line = line_of(&rec);
        if rec.len() == 1 && rec.get(0) == Some("") {
            continue; // blank line
        }
        if rec.len() != n_cols {
            return Err(perr(line, format!("{} fields, but the header has {n_cols}", rec.len())));
        }
        for (c, field) in rec.iter().enumerate() {
            let name = &cols[c].0;
            if c < nd {
                match field.parse::<f64>() {
                    Ok(v) if v.is_finite() => {
                        plausible::check_value(name, v)
                            .map_err(|m| perr(line, format!("column {} (axis '{name}'): {m}", c + 1)))?;
                        coords.push(v)
                    }
                    _ => {
                        return Err(perr(
                            line,
                            format!("axis '{name}': '{}' is not a finite number", quote(field)),
                        ))
                    }
                }
            } else {
                let v = match field {
                    "" | "NaN" | "nan" | "NAN" => f64::NAN,
                    s => match s.parse::<f64>() {
                        Ok(v) if v.is_finite() => v,
                        Ok(_) => {
                            return Err(perr(line, format!("output '{name}': {} is infinite", quote(field))));
                        }
                        Err(_) => {
                            return Err(perr(
                                line,
                                format!("output '{name}': '{}' is not a number", quote(field)),
                            ))
                        }
                    },
                };
                plausible::check_value(name, v)
                    .map_err(|m| perr(line, format!("column {} (output '{name}'): {m}", c + 1)))?;
                if let (Some(vc), Some(fc)) = (v_col, f_col) {
                    let at = coords.len() - nd;
                    plausible::check_point(coords[at + vc], coords[at + fc], name, v)
                        .map_err(|m| perr(line, format!("column {} (output '{name}'): {m}", c + 1)))?;
                }
                values.push(v);
            }
        }
        lines.push(line);
    }
    if lines.is_empty() {
        return Err(perr(header_line, "no data rows".into()));
    }
    let wrap = |e: Error| perr(header_line, e.to_string());
    let mut uniques = Vec::with_capacity(nd);
    for d in 0..nd {
        let mut u: Vec<f64> = coords.iter().skip(d).step_by(nd).copied().collect();
        u.sort_by(f64::total_cmp);
        u.dedup();
        uniques.push(u);
    }
    // Every grid point needs its own row, so a grid larger than the rows can never be
    // filled: find its first missing point from the rows alone, before allocating the
    // grid (1,200 distinct values on each of 3 axes would be a 1.7e9-point grid from a
    // 27 KB file).
    let points = uniques.iter().try_fold(1u128, |a, u| a.checked_mul(u.len() as u128));
    if points.is_none_or(|p| p > lines.len() as u128) {
        let first_missing = first_missing_point(&uniques, &coords, nd);
        let last = lines.last().copied().unwrap_or(header_line);
        return Err(perr(
            last,
            format!(
                "the rows do not fill the grid: {} rows for {} points ({}); first missing point {}",
                lines.len(),
                points.map_or("more than 2^128".to_string(), |p| p.to_string()),
                cols[..nd]
                    .iter()
                    .zip(&uniques)
                    .map(|((n, _), u)| format!("{} values of '{n}'", u.len()))
                    .collect::<Vec<_>>()
                    .join(" × "),
                cols[..nd]
                    .iter()
                    .zip(&first_missing)
                    .map(|((n, _), v)| format!("{n}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    let mut axes = Vec::with_capacity(nd);
    for ((name, unit), u) in cols[..nd].iter().zip(uniques) {
        axes.push(Axis::new(name.clone(), unit.clone(), u, layout.discrete.contains(name)).map_err(wrap)?);
    }
    let grid = Grid::new(axes).map_err(wrap)?;
    let outputs = cols[nd..]
        .iter()
        .map(|(n, u)| OutputInfo::new(n.clone(), u.clone()))
        .collect();
    let mut seen: Vec<usize> = vec![0; grid.len()]; // line of the row that set each point, 0 = none
    let mut data = vec![f64::NAN; grid.len() * n_out];
    for (r, &line) in lines.iter().enumerate() {
        let x = &coords[r * nd..(r + 1) * nd];
        let mut p = 0;
        for (d, a) in grid.axes().iter().enumerate() {
            // Exact lookup: the axis was built from these very values.
            let i = a.values().partition_point(|&v| v < x[d]);
            p += i * grid.strides()[d];
        }
        if seen[p] != 0 {
            return Err(perr(
                line,
                format!(
                    "duplicate grid point {} (first given on line {})",
                    describe(&grid, x),
                    seen[p]
                ),
            ));
        }
        seen[p] = line;
        data[p * n_out..(p + 1) * n_out].copy_from_slice(&values[r * n_out..(r + 1) * n_out]);
    }
    if let Some(p) = seen.iter().position(|&l| l == 0) {
        let mut x = vec![0.0; nd];
        grid.coords(p, &mut x);
        let last = lines.last().copied().unwrap_or(header_line);
        return Err(perr(
            last,
            format!(
                "the rows do not fill the grid: {} rows for {} points ({}); first missing point {}",
                lines.len(),
                grid.len(),
                grid.axes()
                    .iter()
                    .map(|a| format!("{} values of '{}'", a.len(), a.name()))
                    .collect::<Vec<_>>()
                    .join(" × "),
                describe(&grid, &x)
            ),
        ));
    }
    GridMap::from_data(grid, outputs, data).map_err(wrap)
}

/// The first grid point (row-major over the sorted unique values) that no row
/// gives, found from the rows' sorted point numbers, without the grid; only
/// called when the grid has more points than there are rows, so one is missing.
fn first_missing_point(uniques: &[Vec<f64>], coords: &[f64], nd: usize) -> Vec<f64> {
    let mut strides = vec![1u128; nd];
    for d in (0..nd.saturating_sub(1)).rev() {
        strides[d] = strides[d + 1].saturating_mul(uniques[d + 1].len() as u128);
    }
    let mut idx: Vec<u128> = coords
        .chunks_exact(nd)
        .map(|x| {
            (0..nd)
                .map(|d| uniques[d].partition_point(|&v| v < x[d]) as u128 * strides[d])
                .fold(0u128, u128::saturating_add)
        })
        .collect();
    idx.sort_unstable();
    idx.dedup();
    let k = idx
        .iter()
        .enumerate()
        .find(|&(i, &p)| p != i as u128)
        .map_or(idx.len() as u128, |(i, _)| i as u128);
    (0..nd)
        .map(|d| {
            let i = (k / strides[d]) % uniques[d].len().max(1) as u128;
            uniques[d][i as usize]
        })
        .collect()
}

fn describe(grid: &Grid, x: &[f64]) -> String {
    grid.axes()
        .iter()
        .zip(x)
        .map(|(a, v)| format!("{}={v}", a.name()))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::native::tests::{assert_bit_identical, awkward_map};
    use crate::map::QuasiStaticMap;

    fn layout() -> CsvLayout {
        CsvLayout {
            n_axes: 2,
            discrete: vec!["gear".into()],
        }
    }

    /// The awkward map with outputs capsimo does not know by name, so that its
    /// deliberately implausible values (huge, negative) pass the physics checks.
    fn awkward_unnamed() -> QuasiStaticMap {
        let mut q = awkward_map();
        q.map = GridMap::from_data(
            q.map.grid().clone(),
            vec![OutputInfo::new("y", "kg/s"), OutputInfo::new("nox", "kg/s")],
            q.map.data().to_vec(),
        )
        .unwrap();
        q
    }

    #[test]
    fn csv_round_trip_is_bit_exact() {
        let q = awkward_unnamed();
        let text = write_csv_string(&q.map).unwrap();
        assert!(
            text.starts_with("gear_-,v_w_m/s,f_w_N,y_kg/s,nox_kg/s\n"),
            "{}",
            &text[..60]
        );
        assert!(text.contains("NaN"));
        let back = read_csv_str(&text, Path::new("m.csv"), &CsvLayout::of(&q.map)).unwrap();
        assert_bit_identical(&q.map, &back);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        write_csv(&q.map, &p).unwrap();
        assert_bit_identical(&q.map, &read_csv(&p, &CsvLayout::of(&q.map)).unwrap());
    }

    #[test]
    fn reader_accepts_shuffled_rows_comments_and_blank_nan() {
        let text = "# fuel map from a bench test\n\
                    gear_-, v_w_m/s, mdot_f_kg/s\n\
                    2, 10, 0.5\n\
                    1, 10, \n\
                    1, 0, 0.1\n\
                    \n\
                    2, 0, nan\n";
        let m = read_csv_str(text, Path::new("x.csv"), &layout()).unwrap();
        assert_eq!(m.axes()[0].values(), &[1.0, 2.0]);
        assert!(m.axes()[0].is_discrete());
        assert_eq!(m.axes()[1].unit(), "m/s");
        assert_eq!(m.outputs()[0], OutputInfo::new("mdot_f", "kg/s"));
        assert_eq!(m.get(0, &[0, 0]), Some(0.1));
        assert!(m.get(0, &[0, 1]).unwrap().is_nan());
        assert!(m.get(0, &[1, 0]).unwrap().is_nan());
        assert_eq!(m.get(0, &[1, 1]), Some(0.5));
    }

    #[test]
    fn semicolon_and_tab_separated_files_are_read() {
        for sep in [";", "\t"] {
            let text = ["gear_-", "v_w_m/s", "mdot_f_kg/s"].join(sep)
                + "\n"
                + &["1", "0", "0.25"].join(sep)
                + "\n"
                + &["1", "1", "0.5"].join(sep)
                + "\n";
            let m = read_csv_str(&text, Path::new("x.csv"), &layout()).unwrap();
            assert_eq!(m.get(0, &[0, 1]), Some(0.5));
        }
        // Decimal commas are not guessed at: a clear error, not wrong numbers.
        let e = err("gear_-;v_w_m/s;mdot_f_kg/s\n1;0,5;0,25\n");
        assert!(e.contains("maps/ice.csv:2:") && e.contains("'0,5'"), "{e}");
    }

    fn err(text: &str) -> String {
        read_csv_str(text, Path::new("maps/ice.csv"), &layout())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn reader_errors_name_file_and_line() {
        let h = "gear_-,v_w_m/s,mdot_f_kg/s\n";
        let e = err(&format!("{h}1,0,0.1\n1,1\n"));
        assert!(e.starts_with("maps/ice.csv:3:") && e.contains("2 fields"), "{e}");
        let e = err(&format!("{h}1,0,0.1\n1,1,0.2\n2,0,0.3\n1,0,0.4\n2,1,0.5\n"));
        assert!(
            e.starts_with("maps/ice.csv:5:") && e.contains("duplicate") && e.contains("line 2"),
            "{e}"
        );
        let e = err(&format!("{h}1,0,0.1\n1,1,0.2\n2,0,0.3\n"));
        assert!(
            e.starts_with("maps/ice.csv:4:") && e.contains("missing") && e.contains("gear=2, v_w=1"),
            "{e}"
        );
        let e = err(&format!("{h}1,zero,0.1\n"));
        assert!(e.starts_with("maps/ice.csv:2:") && e.contains("'v_w'"), "{e}");
        let e = err(&format!("{h}1,0,inf\n"));
        assert!(e.starts_with("maps/ice.csv:2:") && e.contains("infinite"), "{e}");
        let e = err(&format!("{h}1,nan,1\n"));
        assert!(e.contains("not a finite number"), "{e}");
        let e = err("");
        assert!(e.starts_with("maps/ice.csv:1:"), "{e}");
        let e = err(h);
        assert!(e.contains("no data rows"), "{e}");
        let e = err("gear_-,gear_-,x_-\n1,2,3\n");
        assert!(e.contains("twice"), "{e}");
        let e = read_csv_str(
            "a_-,b_-\n1,2\n",
            Path::new("f.csv"),
            &CsvLayout {
                n_axes: 2,
                discrete: vec![],
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("2 axis columns"), "{e}");
        let e = read_csv_str(
            "a_-,b_-\n1,2\n",
            Path::new("f.csv"),
            &CsvLayout {
                n_axes: 1,
                discrete: vec!["gear".into()],
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("'gear'"), "{e}");
    }

    /// 1,200 rows with 1,200 distinct values on each of 3 axes span 1.7e9 points:
    /// refused from the rows alone, before a 27 GB grid is allocated.
    #[test]
    fn a_grid_larger_than_its_rows_is_refused_before_allocating() {
        let mut text = String::from("a_-,b_-,c_-,y_-\n");
        for i in 0..1200 {
            text.push_str(&format!("{i},{},{},1\n", 2 * i, 3 * i));
        }
        let layout = CsvLayout {
            n_axes: 3,
            discrete: vec![],
        };
        let t0 = std::time::Instant::now();
        let e = read_csv_str(&text, Path::new("big.csv"), &layout)
            .unwrap_err()
            .to_string();
        assert!(t0.elapsed().as_secs_f64() < 1.0, "{:?}", t0.elapsed());
        assert!(
            e.starts_with("big.csv:1201:") && e.contains("1200 rows for 1728000000 points"),
            "{e}"
        );
        // Row 0 is (0, 0, 0); the next grid point, (0, 0, 3), has no row.
        assert!(e.contains("first missing point a=0, b=0, c=3"), "{e}");
    }

    #[test]
    fn known_quantities_are_checked_with_line_and_column() {
        let e = err("gear_-,v_w_km/h,mdot_f_kg/s\n1,0,0.1\n");
        assert!(
            e.starts_with("maps/ice.csv:1:") && e.contains("column 2") && e.contains("km/h"),
            "{e}"
        );
        let e = err("gear_-,v_w_m/s,mdot_f_kg/s\n1,0,0.1\n1,1,1e30\n");
        assert!(
            e.starts_with("maps/ice.csv:3:") && e.contains("column 3") && e.contains("plausible"),
            "{e}"
        );
        let e = err("gear_-,v_w_m/s,mdot_f_kg/s\n1,0,-0.1\n");
        assert!(e.starts_with("maps/ice.csv:2:") && e.contains("mdot_f"), "{e}");
        let e = err("gear_-,v_w_m/s,mdot_f_kg/s\n1,0,0.1\n1,1e4,0.1\n");
        assert!(e.starts_with("maps/ice.csv:3:") && e.contains("v_w"), "{e}");
    }

    #[test]
    fn writer_rejects_units_with_underscores() {
        let g = Grid::new(vec![Axis::regular("x", "m_s", 0.0, 1.0, 2).unwrap()]).unwrap();
        let m = GridMap::new(g, vec![OutputInfo::new("y", "-")]).unwrap();
        assert!(write_csv_string(&m).unwrap_err().to_string().contains("'_'"));
    }
}
