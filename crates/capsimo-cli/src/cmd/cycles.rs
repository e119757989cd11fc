//! `capsimo cycles`: list the built-in drive cycles, or check and summarise
//! given cycles (built-in names or CSV files), with their summary figures.

use std::io::Write;

use anyhow::Context;
use capsimo::cycle::{CycleInfo, DriveCycle, SpeedUnit};

/// Arguments of `capsimo cycles`.
#[derive(clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Show these instead of all built-in cycles: built-in names or CSV files
    /// (a CSV file is checked exactly as a study would load it).
    pub cycles: Vec<String>,
    /// Unit of a bare `speed` column in the CSV files: mps, kmh or mph.
    #[arg(long)]
    pub units: Option<SpeedUnit>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let names: Vec<String> = if args.cycles.is_empty() {
        DriveCycle::builtin_names().iter().map(|n| n.to_string()).collect()
    } else {
        args.cycles
    };
    let infos = names
        .iter()
        .map(|n| {
            DriveCycle::resolve_with_units(n, args.units)
                .map(|c| c.info())
                .with_context(|| format!("loading cycle '{n}'"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let text = if args.json {
        format!("{}\n", serde_json::to_string_pretty(&infos)?)
    } else {
        table(&infos)
    };
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        // `capsimo cycles | head` closing the pipe early is not an error.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("writing to stdout"),
        _ => Ok(()),
    }
}

/// An aligned text table: name left, figures right-aligned under their headers.
fn table(infos: &[CycleInfo]) -> String {
    const HEADERS: [&str; 5] = ["name", "duration s", "distance km", "max km/h", "avg km/h"];
    let rows: Vec<[String; 5]> = infos
        .iter()
        .map(|i| {
            [
                i.name.clone(),
                format!("{:.0}", i.duration_s),
                format!("{:.3}", i.distance_km),
                format!("{:.1}", i.max_speed_kmh),
                format!("{:.1}", i.avg_speed_kmh),
            ]
        })
        .collect();
    let mut width = HEADERS.map(str::len);
    for row in &rows {
        for (w, cell) in width.iter_mut().zip(row) {
            *w = (*w).max(cell.len());
        }
    }
    let mut out = String::new();
    let mut line = |cells: [&str; 5]| {
        let mut s = format!("{:<w$}", cells[0], w = width[0]);
        for (cell, w) in cells.iter().zip(width).skip(1) {
            s.push_str(&format!("  {cell:>w$}"));
        }
        out.push_str(s.trim_end());
        out.push('\n');
    };
    line(HEADERS);
    for row in &rows {
        line([&row[0], &row[1], &row[2], &row[3], &row[4]]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_columns_line_up() {
        let infos: Vec<CycleInfo> = ["nedc", "artemis_motorway_150"]
            .iter()
            .map(|n| DriveCycle::builtin(n).unwrap().info())
            .collect();
        let t = table(&infos);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(lines[0].starts_with("name "));
        // Right-aligned columns: every line has the same length.
        assert!(lines.iter().all(|l| l.len() == lines[0].len()), "{t}");
        assert!(lines[1].contains("11.013") && lines[1].contains("120.0"), "{t}");
    }
}
