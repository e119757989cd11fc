//! What `run` and `optimize` show and write of a study's outcome: the data
//! files (the library's writers), the figures and report.html
//! (capsimo-report), and the tables on stdout.

use std::path::Path;

use capsimo::pipeline::StudyOutcome;
use capsimo::study::Study;

/// Writes every output of the study into `dir` (the staging folder).
pub fn write_study(study: &Study, outcome: &StudyOutcome, dir: &Path) -> anyhow::Result<()> {
    outcome.write_data(study, dir)?;
    capsimo_report::study::write_study_report(study, outcome, dir)?;
    Ok(())
}

/// The convergence sweep, as a table on stdout.
pub fn print_convergence(outcome: &StudyOutcome) {
    let Some(c) = &outcome.convergence else { return };
    outln!(
        "\nConvergence of the optimum ({}), fuel against the DP grid:",
        c.configuration
    );
    outln!(
        "{:>10} {:>14} {:>12} {:>10} {:>14} {:>9}",
        "soc pts",
        "control pts",
        "l/100 km",
        "fuel g",
        "vs finest %",
        "wall s"
    );
    for p in &c.points {
        outln!(
            "{:>10} {:>14} {:>12.4} {:>10.2} {:>14.3} {:>9.2}",
            p.soc_points,
            p.control_points,
            p.fuel_l_per_100km,
            p.fuel_kg * 1000.0,
            c.relative_to_finest_percent(p),
            p.wall_s
        );
    }
}

/// Every figure with its final soc and charge-corrected value, on stdout.
pub fn print_results(outcome: &StudyOutcome) {
    let results = &outcome.results;
    outln!(
        "\n{:<14} {:<52} {:>9} {:>9} {:>11} {:>11} {:>8}",
        "configuration",
        "figure",
        "l/100 km",
        "final soc",
        "corrected",
        "kWh/100 km",
        "impr. %"
    );
    for c in &results.configurations {
        for (i, f) in c.figures.iter().enumerate() {
            outln!(
                "{:<14} {:<52} {:>9.3} {:>9} {:>11} {:>11} {:>8}{}",
                if i == 0 { c.name.as_str() } else { "" },
                f.what.chars().take(52).collect::<String>(),
                f.fuel_l_per_100km,
                fmt_opt(f.soc_final, 4),
                fmt_opt(f.charge_corrected_l_per_100km, 3),
                fmt_opt(f.electricity_kwh_per_100km, 2),
                if i == 0 {
                    fmt_opt(c.improvement_percent, 1)
                } else {
                    String::new()
                },
                if f.leaves_soc_window == Some(true) {
                    "  (soc leaves the window)"
                } else {
                    ""
                }
            );
        }
    }
    outln!("(corrected: fuel at net battery energy zero, see report.html; kWh/100 km: a charge-depleting study's electricity)");
    print_headline(outcome);
    if let Some(d) = &results.dp {
        outln!(
            "DP: {} soc × {} controls × {} stages, {:.2} s, {:.3e} evaluations/s",
            d.soc_points,
            d.control_points,
            d.stages,
            d.wall_s,
            d.evaluations_per_s
        );
    }
}

/// The headline, on its own line, when it is not the raw fuel's improvement
/// that the table shows (a window or penalty final state).
fn print_headline(outcome: &StudyOutcome) {
    let results = &outcome.results;
    let Some(i) = results.improvement_percent else { return };
    if let Some(c) = results
        .configurations
        .iter()
        .find(|c| c.improvement_charge_corrected_percent == Some(i) && c.improvement_percent != Some(i))
    {
        outln!(
            "headline: {} saves {i:.1} % charge-corrected (its optimum does not end at the initial soc; raw fuel {} %)",
            c.name,
            fmt_opt(c.improvement_percent, 1)
        );
    }
}

/// The last line of `run` and `optimize`, once the outputs are in place.
pub fn print_report_path(root: &Path) {
    outln!("report: {}", root.join("report.html").display());
}

fn fmt_opt(x: Option<f64>, digits: usize) -> String {
    x.filter(|v| v.is_finite())
        .map_or("–".to_string(), |v| format!("{v:.digits$}"))
}
