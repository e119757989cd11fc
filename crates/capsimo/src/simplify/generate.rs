//! The map generator's entry point: for each map a powertrain needs, run the
//! chains of the grid in parallel (one model per worker), assemble the map and
//! its force limits, validate it on the cycle, refine the grid while the fit is
//! too low, and keep every finished chain in a resumable, cached journal.

use super::chain::{chain_error, chain_label, ChainResult, ChainRunner, Prior, StopRule};
use super::grid::{ChainId, MapGrid, MapKind};
use super::journal::Journal;
use super::progress::{Observer, Progress};
use super::validate::{validate_map, Validation};
use crate::cycle::DriveCycle;
use crate::map::{names, Axis, ForceLimits, Grid, GridMap, MapMeta, MapSet, OutputInfo, QuasiStaticMap};
use crate::model::{BoundModel, ModelFactory, ModelIdentity, Powertrain, Role};
use crate::study::SimplifySettings;
use crate::{Error, Result};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Bumped whenever a change to the generator changes the maps it makes, so
/// old caches are not reused.
const GENERATOR_VERSION: &str = "simplify-6";
/// A refined round may replay this much less of the cycle [fraction] than the best so
/// far and still count: a fit over fewer samples is not comparable otherwise.
const COVERAGE_SLACK: f64 = 0.01;
/// A refined round must raise the fit by at least this much [%] to count as improving.
const MIN_FIT_GAIN_PERCENT: f64 = 0.1;
/// Highest gear number probed when the study does not list gears.
const MAX_GEAR_PROBE: u32 = 16;

/// What to simplify and how.
#[derive(Clone, Copy)]
pub struct Job<'a> {
    /// Makes the model instances (one per worker).
    pub factory: &'a dyn ModelFactory,
    /// Which maps are needed: conventional → f_ICE; parallel → f_ICE and f_EM.
    pub powertrain: Powertrain,
    /// Cycle to validate on (Section 3.7); `None` skips validation and refinement.
    pub cycle: Option<&'a DriveCycle>,
    pub settings: &'a SimplifySettings,
    /// Battery window the soc levels of f_EM span when the settings list none.
    pub soc_window: (f64, f64),
    /// Where journals (and so the cache) live; `None` keeps everything in memory.
    pub cache_dir: Option<&'a Path>,
    /// Also simulate every operating point for the slowest settling time (paper 6.1).
    pub compare_fixed_stop: bool,
}

/// Everything one round of one map produced.
#[derive(Debug, Clone, Serialize)]
pub struct RoundReport {
    pub round: usize,
    pub speed_step_mps: f64,
    pub force_step_n: f64,
    pub grid_points: usize,
    pub operational_points: usize,
    /// Points that never settled inside the region (holes, NaN).
    pub unsettled_points: usize,
    /// Points that never settled beyond the last accepted force of their speed (outside).
    pub unsettled_beyond_limit_points: usize,
    /// New grid points simulated in this round (tests included).
    pub simulated_points: usize,
    /// Region tests (points simulated and found outside).
    pub region_tests: usize,
    pub simulated_s: f64,
    pub wall_s: f64,
    /// Chains loaded from the journal instead of simulated.
    pub chains_from_journal: usize,
    pub chains_total: usize,
    /// Fit of the map's output [%] (eq. 18 over the whole cycle; for f_EM the
    /// lowest over its validation soc levels; None without a validation cycle).
    pub fit_percent: Option<f64>,
    /// Share of the cycle the map replayed (for f_EM the lowest over its levels).
    pub coverage: Option<f64>,
    /// Chains that ended early because the model ended the simulation itself, and why.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub chains_ended_by_model: Vec<String>,
    /// Every validation run of the round: (soc held, fit [%], coverage).
    #[serde(default)]
    pub validations: Vec<LevelFit>,
}

/// The fit of one validation run.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LevelFit {
    /// The soc level the run was held at (f_EM), or None.
    pub soc_hold: Option<f64>,
    /// eq. 18 over the whole cycle [%] (None when it cannot be computed).
    pub fit_percent: Option<f64>,
    /// Share of the cycle the map replayed [0, 1].
    pub coverage: f64,
}

/// A point that never settled within the cap.
#[derive(Debug, Clone, Serialize)]
pub struct UnsettledPoint {
    pub gear: u32,
    pub v_w_mps: f64,
    pub f_w_n: f64,
    pub soc: Option<f64>,
}

/// The report of one map (what `simplify.json` holds per map).
#[derive(Debug, Clone, Serialize)]
pub struct MapReport {
    pub map: MapKind,
    /// Grid points of the final grid, before pruning.
    pub grid_points: usize,
    /// Points inside the operating region (defined in the map).
    pub operational_points: usize,
    /// Points inside the region that never settled within the time cap (holes, NaN).
    pub unsettled_points: usize,
    /// Points that never settled beyond the last accepted force of their gear and
    /// speed: outside the region (NaN, beyond the limits), reported apart.
    #[serde(default)]
    pub unsettled_beyond_limit_points: usize,
    /// Grid points simulated over all rounds (tests included; the paper's 54,180).
    pub simulated_points: usize,
    pub region_tests: usize,
    /// Model time simulated over all rounds [s].
    pub simulated_s: f64,
    /// Wall time of generation and validation over all rounds [s] (without the fixed-stop comparison).
    pub wall_s: f64,
    /// Fit per map output [%] (f_EM: one entry per validation soc level,
    /// `dsoc_dt@soc=0.40`), of the selected round.
    pub fit_percent: BTreeMap<String, f64>,
    /// Coverage per map output [fraction of the cycle], keyed as `fit_percent`.
    #[serde(default)]
    pub coverage: BTreeMap<String, f64>,
    pub fit_lim_percent: f64,
    /// Refinement also runs while the coverage is below this [%].
    #[serde(default)]
    pub coverage_lim_percent: f64,
    /// Refinement rounds done after the first grid.
    pub refinement_rounds: usize,
    /// The round whose map was kept: the best fit, at no loss of coverage (a
    /// refined round that fits worse does not replace a coarser one).
    #[serde(default)]
    pub selected_round: usize,
    pub rounds: Vec<RoundReport>,
    /// Up to 100 of the unsettled points.
    pub unsettled: Vec<UnsettledPoint>,
    /// Slowest settling time of any accepted point [s].
    pub slowest_settle_s: f64,
    /// With `compare_fixed_stop`: model time when every point of the first grid
    /// is simulated for `slowest_settle_s` [s], and its ratio to the detector's.
    pub fixed_stop_simulated_s: Option<f64>,
    pub detector_savings_ratio: Option<f64>,
    pub cache_key: String,
}

/// The whole report of a simplification.
#[derive(Debug, Clone, Serialize)]
pub struct SimplifyReport {
    pub model: ModelIdentity,
    pub gears: Vec<u32>,
    pub threads: usize,
    pub maps: Vec<MapReport>,
}

/// What [`generate`] returns.
pub struct SimplifyOutcome {
    /// `f_ice` (and `f_em`) with their force limits.
    pub maps: MapSet,
    /// One per validated map (empty without a cycle).
    pub validations: Vec<Validation>,
    pub report: SimplifyReport,
}

/// Turn the model into validated quasi-static maps (paper Sections 3.3–3.7).
///
/// Results do not depend on the thread count: each chain starts from a reset
/// model and writes its points by grid index. With a cache dir, finished chains
/// are journaled, so an interrupted call resumes and an unchanged call reuses them.
pub fn generate(job: &Job<'_>, observer: &dyn Observer) -> Result<SimplifyOutcome> {
    let kinds: &[MapKind] = match job.powertrain {
        Powertrain::Conventional => &[MapKind::Ice],
        // f_aux before f_EM: f_EM's validation replays the drain where the machine gives no force.
        Powertrain::Parallel => &[MapKind::Ice, MapKind::Aux, MapKind::Em],
        Powertrain::Combined => {
            return Err(Error::Unsupported {
                what: "automatic simplification of the combined powertrain (f_EM1, f_EM2, f_trn)".into(),
                message: "is not implemented; give its maps with `maps = { ... }`".into(),
            })
        }
    };
    let identity = job.factory.identity();
    let spec = job.factory.spec();
    // Check every map's roles before any long run.
    {
        let m = new_bound(job.factory)?;
        // f_EM's roles before f_aux's (they are the same): the error names the map a user knows.
        let mut check = kinds.to_vec();
        check.sort_by_key(|k| *k == MapKind::Aux);
        for k in check {
            m.require(ChainRunner::required_roles(k), &format!("the {k} map"))?;
        }
        if kinds.iter().any(|k| matches!(k, MapKind::Em | MapKind::Aux)) {
            crate::model::check_soc_window(&m, job.soc_window, &job.settings.soc_levels, "study")?;
        }
    }
    let gears = resolve_gears(job)?;
    let threads = worker_count(job);
    let mut maps = MapSet::new();
    let mut validations = Vec::new();
    let mut reports = Vec::new();
    for &kind in kinds {
        let grid0 = MapGrid::from_settings(kind, job.settings, &gears, job.soc_window)?;
        let key = cache_key(&identity, &spec, &grid0, job.settings)?;
        let drain = maps.get(names::F_AUX).cloned();
        let (qs, val, rep) = generate_map(job, observer, grid0, &key, threads, drain.as_ref())?;
        maps.insert(qs);
        validations.extend(val);
        reports.push(rep);
    }
    Ok(SimplifyOutcome {
        maps,
        validations,
        report: SimplifyReport {
            model: identity,
            gears,
            threads,
            maps: reports,
        },
    })
}

fn new_bound(factory: &dyn ModelFactory) -> Result<BoundModel> {
    let model = factory.create().map_err(|e| Error::Model {
        model: factory.identity().name,
        message: format!("create: {}", e.0),
    })?;
    BoundModel::new(model, &factory.spec())
}

fn worker_count(job: &Job<'_>) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let want = if job.settings.threads == 0 {
        cores
    } else {
        job.settings.threads
    };
    want.clamp(1, job.factory.max_instances().max(1))
}

/// The gears to map: the study's list, or every gear the model engages when asked.
fn resolve_gears(job: &Job<'_>) -> Result<Vec<u32>> {
    model_gears(job.factory, job.settings)
}

/// The gears a map of this model covers: the settings' list, or every gear the
/// model engages when asked for it (`gear_request` = k, up to gear 16).
pub fn model_gears(factory: &dyn ModelFactory, settings: &SimplifySettings) -> Result<Vec<u32>> {
    if !settings.gears.is_empty() {
        return Ok(settings.gears.clone());
    }
    let mut m = new_bound(factory)?;
    let mut gears = Vec::new();
    for k in 1..=MAX_GEAR_PROBE {
        m.reset()?;
        // A model may refuse a gear it does not have instead of ignoring it.
        if let Err(e) = m.set(Role::GearRequest, f64::from(k)) {
            if gears.is_empty() {
                return Err(e);
            }
            break;
        }
        m.step(settings.comm_step_s)?;
        if m.get(Role::Gear)?.round() != f64::from(k) {
            break;
        }
        gears.push(k);
    }
    if gears.is_empty() {
        return Err(Error::Model {
            model: m.name().to_string(),
            message: "engages no gear when asked for gear 1 (role gear_request); list the gears in simplify.gears"
                .into(),
        });
    }
    Ok(gears)
}

/// Hash of everything that shapes a map: model identity and spec, the first
/// grid, the detector and simulation settings, and the generator version.
fn cache_key(
    identity: &ModelIdentity,
    spec: &crate::model::InterfaceSpec,
    grid: &MapGrid,
    s: &SimplifySettings,
) -> Result<String> {
    let extra = serde_json::json!({
        "generator": GENERATOR_VERSION,
        "spec": spec,
        "grid": grid,
        "steady": s.steady,
        "comm_step_s": s.comm_step_s,
        "point_time_cap_s": s.point_time_cap_s,
    });
    crate::map::cache_key(identity, &extra)
}

fn journal_path(job: &Job<'_>, key: &str, grid: &MapGrid, name: &str) -> Option<PathBuf> {
    job.cache_dir
        .map(|d| d.join(key).join(format!("{}-{name}.jsonl", grid.kind)))
}

/// The best round so far: its map, validations, number, grid and chain results.
type BestRound = (QuasiStaticMap, Vec<Validation>, usize, MapGrid, Vec<ChainResult>);

/// The soc levels f_EM is validated at: the lowest, middle and highest of the
/// study's window, within the grid's soc levels.
fn validation_socs(grid: &MapGrid, window: (f64, f64)) -> Vec<f64> {
    let (Some(&first), Some(&last)) = (grid.socs.first(), grid.socs.last()) else {
        return Vec::new();
    };
    let lo = window.0.clamp(first, last);
    let hi = window.1.clamp(first, last);
    let mut out = vec![lo, 0.5 * (lo + hi), hi];
    out.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    out
}

/// The worst (fit, coverage) over a round's validations: fit None if any is NaN.
fn worst(vals: &[Validation]) -> (Option<f64>, f64) {
    if vals.is_empty() {
        return (None, 0.0);
    }
    let mut fit = Some(f64::INFINITY);
    let mut cov = f64::INFINITY;
    for v in vals {
        fit = match fit {
            Some(f) if v.fit_percent.is_finite() => Some(if v.fit_percent < f { v.fit_percent } else { f }),
            _ => None,
        };
        if v.coverage < cov {
            cov = v.coverage;
        }
    }
    (fit, cov)
}

/// The key of a validation in the report: the output, with the soc held.
fn fit_key(v: &Validation) -> String {
    match v.soc_hold {
        Some(s) => format!("{}@soc={s:.4}", v.output),
        None => v.output.clone(),
    }
}

fn generate_map(
    job: &Job<'_>,
    observer: &dyn Observer,
    grid0: MapGrid,
    key: &str,
    threads: usize,
    drain: Option<&QuasiStaticMap>,
) -> Result<(QuasiStaticMap, Vec<Validation>, MapReport)> {
    let t_start = Instant::now();
    let kind = grid0.kind;
    let mut grid = grid0.clone();
    let mut prior: Option<Vec<Prior>> = None;
    let mut rounds: Vec<RoundReport> = Vec::new();
    let mut all_results: Vec<ChainResult>;
    let mut best: Option<BestRound> = None;
    let mut first_round_sim_s = 0.0;
    let mut first_round_results: Vec<ChainResult> = Vec::new();
    let mut round = 0;
    let cov_lim = job.settings.coverage_lim_percent / 100.0;
    loop {
        let t_round = Instant::now();
        let journal = journal_path(job, key, &grid, &format!("round{round}"));
        let (results, from_journal) = run_round(
            job,
            observer,
            &grid,
            prior.as_deref(),
            StopRule::Detector,
            journal.as_deref(),
            threads,
            round,
        )?;
        let qs = assemble(job, &grid, &results)?;
        let mut vals = Vec::new();
        // f_aux is not validated on a cycle (nor refined): it is read where f_EM has no value.
        if let (Some(c), false) = (job.cycle, kind == MapKind::Aux) {
            let holds: Vec<Option<f64>> = match kind {
                MapKind::Em => validation_socs(&grid, job.soc_window).into_iter().map(Some).collect(),
                _ => vec![None],
            };
            for hold in holds {
                let at = hold.map(|s| format!(" with soc held at {s:.3}")).unwrap_or_default();
                observer.phase(&format!("{kind} round {round}: validating on cycle '{}'{at}", c.name));
                let mut m = new_bound(job.factory)?;
                vals.push(validate_map(
                    &mut m,
                    &qs,
                    kind,
                    c,
                    job.settings.comm_step_s,
                    hold,
                    drain,
                )?);
            }
        }
        let (fit, coverage) = worst(&vals);
        let validated = !vals.is_empty();
        let sim_s: f64 = results.iter().map(|r| r.simulated_s).sum();
        let unsettled: usize = results.iter().map(|r| r.unsettled.len()).sum();
        let beyond: usize = results.iter().map(|r| r.unsettled_beyond_limit.len()).sum();
        rounds.push(RoundReport {
            round,
            speed_step_mps: grid.speed_step_mps,
            force_step_n: grid.force_step_n,
            grid_points: grid.len(),
            operational_points: qs.map.count_defined(0),
            unsettled_points: unsettled,
            unsettled_beyond_limit_points: beyond,
            simulated_points: results.iter().map(|r| r.simulated_points).sum(),
            region_tests: results.iter().map(|r| r.tests).sum(),
            simulated_s: sim_s,
            wall_s: t_round.elapsed().as_secs_f64(),
            chains_from_journal: from_journal,
            chains_total: results.len(),
            fit_percent: fit.filter(|_| validated),
            coverage: validated.then_some(coverage),
            chains_ended_by_model: results
                .iter()
                .filter_map(|r| {
                    let why = r.ended_by_model.as_ref()?;
                    Some(format!("{}: {why}", chain_label(&grid, r.chain)))
                })
                .collect(),
            validations: vals
                .iter()
                .map(|v| LevelFit {
                    soc_hold: v.soc_hold,
                    fit_percent: v.fit_percent.is_finite().then_some(v.fit_percent),
                    coverage: v.coverage,
                })
                .collect(),
        });
        if unsettled > 0 {
            observer.note(&format!(
                "{kind} round {round}: {unsettled} point(s) inside the region never settled within {} s (left NaN; see `unsettled` in the report)",
                job.settings.point_time_cap_s
            ));
        }
        if beyond > 0 {
            observer.note(&format!(
                "{kind} round {round}: {beyond} point(s) beyond the force limits never settled (outside the region)"
            ));
        }
        if round == 0 {
            first_round_sim_s = sim_s;
            first_round_results = results.clone();
        }
        all_results = results;
        // the best round so far, as (fit, coverage)
        let prev = best.as_ref().and_then(|b| {
            let (f, c) = worst(&b.1);
            f.map(|f| (f, c))
        });
        let improves = |gain: f64| round_improves(fit, coverage, prev, gain);
        if improves(0.0) {
            best = Some((qs, vals, round, grid.clone(), all_results.clone()));
        } else if let Some((pf, _)) = prev {
            observer.note(&format!(
                "{kind}: round {round} fits worse ({} % over {:.1} % of the cycle) than round {} ({pf:.1} %); keeping round {}'s map",
                fit.map_or("NaN".to_string(), |f| format!("{f:.1}")),
                100.0 * coverage,
                best.as_ref().map_or(0, |b| b.2),
                best.as_ref().map_or(0, |b| b.2),
            ));
        }
        let prev_fit = prev.map(|p| p.0);
        if !validated {
            break;
        }
        let Some(fit) = fit else { break };
        let fit_ok = fit >= job.settings.fit_lim_percent;
        let cov_ok = coverage >= cov_lim;
        if fit_ok && cov_ok {
            break;
        }
        let why = match (fit_ok, cov_ok) {
            (false, false) => format!(
                "fit {fit:.1} % < fit_lim {} % and coverage {:.1} % < coverage_lim {} %",
                job.settings.fit_lim_percent,
                100.0 * coverage,
                job.settings.coverage_lim_percent
            ),
            (false, true) => format!("fit {fit:.1} % < fit_lim {} %", job.settings.fit_lim_percent),
            _ => format!(
                "coverage {:.1} % < coverage_lim {} % (fit {fit:.1} %)",
                100.0 * coverage,
                job.settings.coverage_lim_percent
            ),
        };
        if round >= job.settings.max_refinements {
            observer.note(&format!("{kind}: {why} after {round} refinement(s) (max_refinements)"));
            break;
        }
        if let Some(p) = prev_fit {
            // NaN, or a fit bought with lost coverage, counts as not improving.
            if !improves(MIN_FIT_GAIN_PERCENT) {
                observer.note(&format!(
                    "{kind}: refining did not improve the fit ({p:.1} % → {fit:.1} %); the grid is dense enough, \
                     the remaining misfit is transient"
                ));
                break;
            }
        }
        if grid.halved_len().is_none() {
            observer.note(&format!(
                "{kind}: {why}, but a halved grid would exceed {} points; keeping this grid",
                crate::map::MAX_POINTS
            ));
            break;
        }
        observer.note(&format!("{kind}: {why}: halving the grid steps"));
        let fine = grid.halved();
        prior = Some(priors_for(&grid, &fine, &all_results));
        grid = fine;
        round += 1;
    }
    let (qs, vals, selected_round, sel_grid, sel_results) =
        best.ok_or_else(|| Error::Internal("no map produced".to_string()))?;
    let wall_s = t_start.elapsed().as_secs_f64();
    let slowest = first_round_results.iter().map(|r| r.max_settle_s).fold(0.0, f64::max);
    let (fixed_s, ratio) = if job.compare_fixed_stop && slowest > 0.0 {
        observer.phase(&format!(
            "{kind}: comparison run, every point simulated for {slowest:.1} s (fixed stop time)"
        ));
        let journal = journal_path(job, key, &grid0, &format!("fixed{:016x}", slowest.to_bits()));
        let (fixed, _) = run_round(
            job,
            observer,
            &grid0,
            None,
            StopRule::Fixed { duration_s: slowest },
            journal.as_deref(),
            threads,
            0,
        )?;
        let s: f64 = fixed.iter().map(|r| r.simulated_s).sum();
        (Some(s), Some(s / first_round_sim_s))
    } else {
        (None, None)
    };
    let unsettled: Vec<UnsettledPoint> = sel_results
        .iter()
        .flat_map(|r| r.unsettled.iter().copied())
        .take(100)
        .map(|p| unsettled_point(&sel_grid, p))
        .collect();
    let mut fit_percent = BTreeMap::new();
    let mut coverage = BTreeMap::new();
    for v in &vals {
        if v.fit_percent.is_finite() {
            fit_percent.insert(fit_key(v), v.fit_percent);
        }
        coverage.insert(fit_key(v), v.coverage);
    }
    let selected = rounds.get(selected_round).cloned();
    let report = MapReport {
        map: kind,
        grid_points: sel_grid.len(),
        operational_points: qs.map.count_defined(0),
        unsettled_points: selected.as_ref().map_or(0, |r| r.unsettled_points),
        unsettled_beyond_limit_points: selected.as_ref().map_or(0, |r| r.unsettled_beyond_limit_points),
        simulated_points: rounds.iter().map(|r| r.simulated_points).sum(),
        region_tests: rounds.iter().map(|r| r.region_tests).sum(),
        simulated_s: rounds.iter().map(|r| r.simulated_s).sum(),
        wall_s,
        fit_percent,
        coverage,
        fit_lim_percent: job.settings.fit_lim_percent,
        coverage_lim_percent: job.settings.coverage_lim_percent,
        refinement_rounds: round,
        selected_round,
        rounds,
        unsettled,
        slowest_settle_s: slowest,
        fixed_stop_simulated_s: fixed_s,
        detector_savings_ratio: ratio,
        cache_key: key.to_string(),
    };
    Ok((qs, vals, report))
}

/// Whether a round with `fit` [%] over `coverage` [fraction of the cycle] beats the best
/// round so far, `best` = (fit, coverage), by more than `gain` [%]. A round without a
/// fit never does; a fit over a smaller part of the cycle is not comparable.
fn round_improves(fit: Option<f64>, coverage: f64, best: Option<(f64, f64)>, gain: f64) -> bool {
    match (fit, best) {
        (_, None) => true,
        (Some(f), Some((bf, bc))) => f > bf + gain && coverage >= bc - COVERAGE_SLACK,
        (None, Some(_)) => false,
    }
}

fn unsettled_point(grid: &MapGrid, p: usize) -> UnsettledPoint {
    let ns = grid.soc_count();
    let nf = grid.force_count();
    let s = p % ns;
    let f = (p / ns) % nf;
    let v = (p / ns / nf) % grid.speed_count;
    let g = p / ns / nf / grid.speed_count;
    UnsettledPoint {
        gear: grid.gears[g],
        v_w_mps: grid.speed(v),
        f_w_n: grid.force(f),
        soc: grid.socs.get(s).copied(),
    }
}

/// What the refined grid `fine` already knows from the results on `coarse`:
/// old accepted points keep their value, old points outside stay outside,
/// new points and old unsettled points are simulated.
fn priors_for(coarse: &MapGrid, fine: &MapGrid, results: &[ChainResult]) -> Vec<Prior> {
    let mut prior = vec![Prior::Unknown; fine.len()];
    // Every old point starts as outside; accepted and unsettled ones are overwritten.
    for g in 0..coarse.gears.len() {
        for v in 0..coarse.speed_count {
            for f in 0..coarse.force_count() {
                for s in 0..coarse.soc_count() {
                    prior[coarse.refined_index(fine, g, v, f, s)] = Prior::Outside;
                }
            }
        }
    }
    let (ns, nf) = (coarse.soc_count(), coarse.force_count());
    let fine_of = |p: usize| {
        let s = p % ns;
        let f = (p / ns) % nf;
        let v = (p / ns / nf) % coarse.speed_count;
        let g = p / ns / nf / coarse.speed_count;
        coarse.refined_index(fine, g, v, f, s)
    };
    for r in results {
        for &(p, x) in &r.points {
            prior[fine_of(p)] = Prior::Value(x);
        }
        for &p in &r.unsettled {
            prior[fine_of(p)] = Prior::Unknown;
        }
    }
    prior
}

/// Run (or load from the journal) every chain of `grid`.
#[allow(clippy::too_many_arguments)]
fn run_round(
    job: &Job<'_>,
    observer: &dyn Observer,
    grid: &MapGrid,
    prior: Option<&[Prior]>,
    stop: StopRule,
    journal_path: Option<&Path>,
    threads: usize,
    round: usize,
) -> Result<(Vec<ChainResult>, usize)> {
    let chains = grid.chains();
    let (journal, loaded) = match journal_path {
        Some(p) => {
            let (j, done) = Journal::open(p)?;
            (Some(Mutex::new(j)), done)
        }
        None => (None, Vec::new()),
    };
    let mut slots: HashMap<ChainId, ChainResult> = HashMap::new();
    for r in loaded {
        if chains.contains(&r.chain) {
            slots.insert(r.chain, r);
        }
    }
    let from_journal = slots.len();
    let todo: Vec<ChainId> = chains.iter().copied().filter(|c| !slots.contains_key(c)).collect();
    observer.phase(&format!(
        "{} round {round}: {} chains ({} from the journal), {} grid points, {} worker(s)",
        grid.kind,
        chains.len(),
        from_journal,
        grid.len(),
        threads
    ));
    let per_chain = grid.points_per_chain();
    let t0 = Instant::now();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(from_journal);
    let sim_total = Mutex::new(slots.values().map(|r| r.simulated_s).sum::<f64>());
    let failed = AtomicBool::new(false);
    let first_error: Mutex<Option<Error>> = Mutex::new(None);
    let finished: Mutex<Vec<ChainResult>> = Mutex::new(Vec::new());
    let n_workers = threads.min(todo.len()).max(1);
    let report_error = |e: Error| {
        failed.store(true, Ordering::SeqCst);
        if let Ok(mut slot) = first_error.lock() {
            slot.get_or_insert(e);
        }
    };
    let worker = || {
        let mut runner = match new_bound(job.factory).and_then(|m| ChainRunner::new(m, grid, job.settings, stop)) {
            Ok(r) => r,
            Err(e) => return report_error(e),
        };
        loop {
            if failed.load(Ordering::SeqCst) || observer.should_stop() {
                failed.store(true, Ordering::SeqCst);
                return;
            }
            let i = next.fetch_add(1, Ordering::SeqCst);
            let Some(&chain) = todo.get(i) else { return };
            let r = match runner.run(chain, prior) {
                Ok(r) => r,
                Err(e) => return report_error(chain_error(grid, chain, e)),
            };
            if let Some(why) = &r.ended_by_model {
                observer.note(&format!("{}: {why}", chain_label(grid, chain)));
            }
            if let Some(j) = &journal {
                let appended = j
                    .lock()
                    .map_err(|_| Error::Internal("journal lock poisoned".to_string()))
                    .and_then(|mut j| j.append(&r));
                if let Err(e) = appended {
                    return report_error(e);
                }
            }
            let d = done.fetch_add(1, Ordering::SeqCst) + 1;
            let sim = sim_total.lock().map(|mut s| {
                *s += r.simulated_s;
                *s
            });
            let elapsed = t0.elapsed().as_secs_f64();
            let new_done = d - from_journal;
            let eta = elapsed / new_done as f64 * (chains.len() - d) as f64;
            observer.progress(&Progress {
                map: grid.kind,
                round,
                points_done: d * per_chain,
                points_total: chains.len() * per_chain,
                chains_done: d,
                chains_total: chains.len(),
                simulated_s: sim.unwrap_or(f64::NAN),
                elapsed_s: elapsed,
                eta_s: eta,
            });
            if let Ok(mut f) = finished.lock() {
                f.push(r);
            }
        }
    };
    if !todo.is_empty() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n_workers)
            .build()
            .map_err(|e| Error::Internal(format!("cannot start {n_workers} worker threads: {e}")))?;
        pool.broadcast(|_| worker());
    }
    if let Some(e) = first_error.into_inner().ok().flatten() {
        return Err(e);
    }
    for r in finished.into_inner().unwrap_or_default() {
        slots.insert(r.chain, r);
    }
    if slots.len() < chains.len() {
        return Err(Error::Interrupted {
            what: format!("{} map generation", grid.kind),
            finished: slots.len(),
            total: chains.len(),
            unit: "chains".into(),
            kept_in: journal_path.map(Path::to_path_buf),
            resume: format!(
                "they are kept in {} — run again to resume",
                journal_path.map_or_else(|| "memory only (no cache dir)".to_string(), |p| p.display().to_string())
            ),
        });
    }
    let ordered = chains.iter().filter_map(|c| slots.remove(c)).collect();
    Ok((ordered, from_journal))
}

/// Build the map and its force limits from the chain results (by grid index,
/// so the order in which chains finished does not matter).
fn assemble(job: &Job<'_>, grid: &MapGrid, results: &[ChainResult]) -> Result<QuasiStaticMap> {
    let mut values = vec![f64::NAN; grid.len()];
    for r in results {
        for &(p, x) in &r.points {
            values[p] = x;
        }
    }
    let gears: Vec<f64> = grid.gears.iter().map(|&g| f64::from(g)).collect();
    let speeds: Vec<f64> = (0..grid.speed_count).map(|i| grid.speed(i)).collect();
    let forces: Vec<f64> = (0..grid.force_count()).map(|j| grid.force(j)).collect();
    let gear_axis = Axis::discrete(names::GEAR, "-", gears)?;
    let speed_axis = Axis::new(names::SPEED, "m/s", speeds, false)?;
    let soc_axis = || Axis::new(names::SOC, "-", grid.socs.clone(), false);
    let (kind_name, axes, output) = match grid.kind {
        MapKind::Ice => (
            names::F_ICE,
            vec![
                gear_axis.clone(),
                speed_axis.clone(),
                Axis::new(names::FORCE, "N", forces, false)?,
            ],
            OutputInfo::new(names::MDOT_F, "kg/s"),
        ),
        MapKind::Em => (
            names::F_EM,
            vec![
                gear_axis.clone(),
                speed_axis.clone(),
                Axis::new(names::FORCE, "N", forces, false)?,
                soc_axis()?,
            ],
            OutputInfo::new(names::DSOC_DT, "1/s"),
        ),
        // One force (0 N): the point number is the (gear, v_w, soc) number.
        MapKind::Aux => (
            names::F_AUX,
            vec![gear_axis.clone(), speed_axis.clone(), soc_axis()?],
            OutputInfo::new(names::DSOC_DT, "1/s"),
        ),
    };
    let map = GridMap::from_output_arrays(Grid::new(axes)?, vec![output], &[values])?;
    // Limits as measured: per (gear, speed) and, for f_EM, per soc level, each the
    // force range its own chain accepted. A speed a chain could not hold is NaN for
    // that chain only; nothing is intersected across soc levels.
    let limits = if grid.kind == MapKind::Aux {
        None
    } else {
        let (ng, nv, ns) = (grid.gears.len(), grid.speed_count, grid.soc_count());
        let mut lo = vec![f64::NAN; ng * nv * ns];
        let mut hi = vec![f64::NAN; ng * nv * ns];
        for r in results {
            for (v, range) in r.ranges.iter().enumerate() {
                let k = (r.chain.gear_index * nv + v) * ns + r.chain.soc_index;
                if let Some((a, b)) = range {
                    lo[k] = grid.force(*a);
                    hi[k] = grid.force(*b);
                }
            }
        }
        let leading = Grid::new(vec![gear_axis, speed_axis])?;
        Some(match grid.kind {
            MapKind::Em => {
                ForceLimits::with_trailing(leading, Grid::new(vec![soc_axis()?])?, names::FORCE, "N", lo, hi)?
            }
            _ => ForceLimits::new(leading, names::FORCE, "N", lo, hi)?,
        })
    };
    let mut meta = MapMeta::new(kind_name, Some(job.factory.identity()), "simplify");
    meta.provenance.params = serde_json::json!({
        "speed_step_mps": grid.speed_step_mps,
        "force_step_n": grid.force_step_n,
        "soc_levels": grid.socs,
        "steady": job.settings.steady,
        "comm_step_s": job.settings.comm_step_s,
        "point_time_cap_s": job.settings.point_time_cap_s,
    });
    Ok(QuasiStaticMap { meta, map, limits })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refined_round_counts_only_if_it_fits_better_over_as_much_of_the_cycle() {
        // the first round is always the best so far
        assert!(round_improves(Some(50.0), 0.5, None, MIN_FIT_GAIN_PERCENT));
        // better fit, same coverage
        assert!(round_improves(Some(95.3), 1.0, Some((95.0, 1.0)), MIN_FIT_GAIN_PERCENT));
        // a gain below the threshold is not an improvement (the grid is dense enough)
        assert!(!round_improves(
            Some(95.05),
            1.0,
            Some((95.0, 1.0)),
            MIN_FIT_GAIN_PERCENT
        ));
        // worse fit
        assert!(!round_improves(Some(46.3), 1.0, Some((95.0, 1.0)), 0.0));
        // a higher fit over much less of the cycle (holes in the refined map) is not comparable
        assert!(!round_improves(Some(94.6), 0.53, Some((91.0, 0.72)), 0.0));
        // within the coverage slack it is
        assert!(round_improves(Some(95.3), 0.991, Some((95.0, 1.0)), 0.0));
        // no fit (NaN or no validation) never replaces a fitted round
        assert!(!round_improves(None, 1.0, Some((80.0, 1.0)), 0.0));
    }
}
