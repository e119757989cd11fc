//! The study pipeline as a library call: `simplify_study` and `run_study` with a
//! resolver of the caller's own (here the analytic toy model for any
//! `builtin:` reference, as a Python package might resolve its own models), an
//! observer that sees the typed events and checkpoints and can stop the run,
//! and the typed results a caller reads without any file.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use capsimo::model::ModelFactory;
use capsimo::pipeline::{
    run_study, simplify_study, Checkpoint, Event, Mode, ModelRef, ModelResolver, RunOptions, SimplifyOptions,
    StudyObserver,
};
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{Observer, Progress};
use capsimo::study::Study;

struct Toy;

impl ModelResolver for Toy {
    fn resolve(&self, r: &ModelRef) -> capsimo::Result<Box<dyn ModelFactory>> {
        assert_eq!(r.model, "builtin:toy");
        Ok(Box::new(ToyFactory::new(ToyParams::default())))
    }
}

/// Records the events and checkpoints; stops after `stop_after` finished chains (like a Ctrl-C).
struct Recorder {
    stop_after: usize,
    chains: AtomicUsize,
    events: Mutex<Vec<String>>,
}

impl Recorder {
    fn new(stop_after: usize) -> Self {
        Recorder {
            stop_after,
            chains: AtomicUsize::new(0),
            events: Mutex::new(Vec::new()),
        }
    }
    fn seen(&self) -> Vec<String> {
        self.events.lock().unwrap().clone()
    }
}

impl Observer for Recorder {
    fn progress(&self, _p: &Progress) {
        self.chains.fetch_add(1, Ordering::SeqCst);
    }
    fn should_stop(&self) -> bool {
        self.chains.load(Ordering::SeqCst) >= self.stop_after
    }
}

impl StudyObserver for Recorder {
    fn event(&self, e: &Event<'_>) {
        let name = match e {
            Event::Estimate(_) => "estimate".to_string(),
            Event::Simplifying { configuration, .. } => format!("simplifying {configuration}"),
            Event::MapsMade { configuration, .. } => format!("maps {configuration}"),
            Event::DrivingOwnController { configuration } => format!("driving {configuration}"),
            Event::Optimising { configuration } => format!("optimising {configuration}"),
            Event::Replaying { configuration } => format!("replaying {configuration}"),
            _ => "other".to_string(),
        };
        self.events.lock().unwrap().push(name);
    }
    fn checkpoint(&self, c: &Checkpoint<'_>) {
        let name = match c {
            Checkpoint::MapsCached { configuration, .. } => format!("cached {configuration}"),
            Checkpoint::Evaluated { configuration } => format!("evaluated {configuration}"),
            _ => "other".to_string(),
        };
        self.events.lock().unwrap().push(name);
    }
}

fn study(dir: &std::path::Path) -> Study {
    let mut cyc = String::from("time_s,speed_mps\n");
    for t in 0..=40 {
        let v = match t {
            0..=2 => 0.0,
            3..=10 => (t - 2) as f64,
            11..=25 => 8.0,
            26..=33 => (33 - t) as f64,
            _ => 0.0,
        };
        cyc.push_str(&format!("{t},{v}\n"));
    }
    std::fs::write(dir.join("cycle.csv"), cyc).unwrap();
    let text = r#"[study]
name = "toy"
cycle = "cycle.csv"

[[configurations]]
name = "toy"
powertrain = "parallel"
model = "builtin:toy"
baseline = true

[simplify]
speed_max_mps = 12.0
speed_step_mps = 4.0
force_max_n = 3000.0
force_step_n = 500.0
soc_level_count = 2
max_refinements = 0
gears = [1, 2]
threads = 2
"#;
    let p = dir.join("toy.toml");
    std::fs::write(&p, text).unwrap();
    Study::load(&p).unwrap()
}

#[test]
fn a_study_stopped_by_its_observer_resumes_and_tells_its_steps() {
    let tmp = tempfile::tempdir().unwrap();
    let study = study(tmp.path());
    let cache = tmp.path().join("cache");
    let opts = SimplifyOptions {
        only: None,
        cache_dir: cache.clone(),
        compare_fixed_stop: false,
    };
    // Stopped after one chain: a typed, resumable error, the finished chains kept in the cache.
    let stop = Recorder::new(1);
    let err = simplify_study(&study, &Toy, &stop, &opts).err().expect("stopped");
    assert!(err.is_interrupted(), "{err}");
    assert!(err.to_string().contains("configuration 'toy'"), "{err}");
    assert!(stop.seen().contains(&"estimate".to_string()), "{:?}", stop.seen());
    // The whole study then runs from the cache, with every step told to the observer.
    let all = Recorder::new(usize::MAX);
    let run_opts = RunOptions {
        mode: Mode::Run,
        convergence: false,
        cache_dir: cache,
    };
    // The toy model has no split-command roles: the study runs from the cache up to the
    // replay, which is refused naming the missing role (typed, matched through the context).
    let err = run_study(&study, &Toy, &all, &run_opts).err().expect("no replay roles");
    match err.root() {
        capsimo::Error::MissingRole { role, .. } => assert_eq!(role, "split_command_enable", "{err}"),
        other => panic!("not MissingRole: {other:?}"),
    }
    assert!(err.to_string().starts_with("configuration 'toy': "), "{err}");
    let seen = all.seen();
    for want in [
        "estimate",
        "simplifying toy",
        "maps toy",
        "cached toy",
        "driving toy",
        "optimising toy",
        "replaying toy",
    ] {
        assert!(seen.contains(&want.to_string()), "{want} missing from {seen:?}");
    }
    let pos = |w: &str| seen.iter().position(|s| s == w).unwrap();
    assert!(pos("cached toy") < pos("driving toy") && pos("optimising toy") < pos("replaying toy"));
    assert!(!seen.contains(&"evaluated toy".to_string()), "{seen:?}");
    // Maps only (no model run): the typed results a caller reads without any file.
    let made = simplify_study(&study, &Toy, &Recorder::new(usize::MAX), &opts).unwrap();
    let (name, outcome) = &made.configurations[0];
    assert_eq!(name, "toy");
    assert!(outcome.maps.get("f_ice").is_some() && outcome.maps.get("f_em").is_some());
    assert!(
        outcome.report.maps[0].rounds[0].chains_from_journal > 0,
        "the interrupted chains are reused"
    );
    let json = made.report_json(&study).unwrap();
    assert_eq!(json["configurations"][0]["name"], "toy");
}
