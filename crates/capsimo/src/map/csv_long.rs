//! Long-format CSV for maps: one row per grid point, axis columns first, then
//! output columns, each header cell `name_unit`. The reader rebuilds the grid
//! from the unique axis values, so maps made elsewhere (spreadsheets, other
//! tools) can be brought in; it rejects ragged, duplicate and missing points.

use std::path::Path;

use super::axis::Axis;
use super::grid::{Grid, GridMap, OutputInfo};
use super::native::write_atomic;
use crate::{Error, Result};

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
    let werr = |e: csv::Error| Error::Other(format!("cannot write CSV: {e}"));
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
    let bytes = w
        .into_inner()
        .map_err(|e| Error::Other(format!("cannot write CSV: {e}")))?;
    String::from_utf8(bytes).map_err(|e| Error::Other(format!("CSV is not UTF-8: {e}")))
}

/// Writes the map as long-format CSV to `path`.
pub fn write_csv(map: &GridMap, path: &Path) -> Result<()> {
    write_atomic(path, write_csv_string(map)?.as_bytes())
}

/// Reads a long-format CSV map file.
pub fn read_csv(path: &Path, layout: &CsvLayout) -> Result<GridMap> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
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
        if cols[..i].iter().any(|(n, _)| n == name) {
            return Err(perr(header_line, format!("column name '{name}' appears twice")));
        }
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
                    Ok(v) if v.is_finite() => coords.push(v),
                    _ => return Err(perr(line, format!("axis '{name}': '{field}' is not a finite number"))),
                }
            } else {
                let v = match field {
                    "" | "NaN" | "nan" | "NAN" => f64::NAN,
                    s => match s.parse::<f64>() {
                        Ok(v) if v.is_finite() => v,
                        Ok(_) => {
                            return Err(perr(line, format!("output '{name}': {field} is infinite")));
                        }
                        Err(_) => return Err(perr(line, format!("output '{name}': '{field}' is not a number"))),
                    },
                };
                values.push(v);
            }
        }
        lines.push(line);
    }
    if lines.is_empty() {
        return Err(perr(header_line, "no data rows".into()));
    }
    let wrap = |e: Error| perr(header_line, e.to_string());
    let mut axes = Vec::with_capacity(nd);
    for (d, (name, unit)) in cols[..nd].iter().enumerate() {
        let mut u: Vec<f64> = coords.iter().skip(d).step_by(nd).copied().collect();
        u.sort_by(f64::total_cmp);
        u.dedup();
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

    fn layout() -> CsvLayout {
        CsvLayout {
            n_axes: 2,
            discrete: vec!["gear".into()],
        }
    }

    #[test]
    fn csv_round_trip_is_bit_exact() {
        let q = awkward_map();
        let text = write_csv_string(&q.map).unwrap();
        assert!(
            text.starts_with("gear_-,v_w_m/s,f_w_N,mdot_f_kg/s,nox_kg/s\n"),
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

    #[test]
    fn writer_rejects_units_with_underscores() {
        let g = Grid::new(vec![Axis::regular("x", "m_s", 0.0, 1.0, 2).unwrap()]).unwrap();
        let m = GridMap::new(g, vec![OutputInfo::new("y", "-")]).unwrap();
        assert!(write_csv_string(&m).unwrap_err().to_string().contains("'_'"));
    }
}
