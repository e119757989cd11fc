//! An interrupted generation resumes from its journal: no finished chain is
//! lost or recomputed, and the maps equal those of an uninterrupted run bit
//! for bit. An unchanged second run is served entirely from the cache.

use capsimo::map::QuasiStaticMap;
use capsimo::model::Powertrain;
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Observer, Progress, Silent, SimplifyOutcome};
use capsimo::study::SimplifySettings;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

fn settings() -> SimplifySettings {
    SimplifySettings {
        speed_max_mps: 20.0,
        speed_step_mps: 4.0,
        force_max_n: 6000.0,
        force_step_n: 400.0,
        soc_levels: vec![0.45, 0.55],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    }
}

/// Stops the generation once `after` chains have finished (like a Ctrl-C).
struct StopAfter {
    after: usize,
    seen: AtomicUsize,
}

impl Observer for StopAfter {
    fn progress(&self, _p: &Progress) {
        self.seen.fetch_add(1, Ordering::SeqCst);
    }
    fn should_stop(&self) -> bool {
        self.seen.load(Ordering::SeqCst) >= self.after
    }
}

fn run(cache: Option<&Path>, obs: &dyn Observer) -> capsimo::Result<SimplifyOutcome> {
    let f = ToyFactory::new(ToyParams::default());
    let s = settings();
    let job = Job {
        factory: &f,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &s,
        soc_window: (0.4, 0.6),
        cache_dir: cache,
        compare_fixed_stop: false,
    };
    generate(&job, obs)
}

fn bits(q: &QuasiStaticMap) -> Vec<u64> {
    // f_ICE and f_EM carry limits; the no-traction drain f_aux (one force, 0 N) has none.
    let (lo, hi): (&[f64], &[f64]) = match &q.limits {
        Some(l) => (l.min(), l.max()),
        None => (&[], &[]),
    };
    q.map.data().iter().chain(lo).chain(hi).map(|x| x.to_bits()).collect()
}

fn journal_lines(dir: &Path) -> usize {
    let mut n = 0;
    for e in walk(dir) {
        if e.extension().is_some_and(|x| x == "jsonl") {
            n += std::fs::read_to_string(&e).expect("journal readable").lines().count();
        }
    }
    n
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("cache dir readable") {
        let p = e.expect("dir entry").path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn interrupted_run_resumes_bit_identically() {
    let reference = run(None, &Silent).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // 5 gears -> 5 f_ICE chains; stop after 2 (in-flight chains still finish and are kept).
    let stop = StopAfter {
        after: 2,
        seen: AtomicUsize::new(0),
    };
    let err = run(Some(dir.path()), &stop).err().expect("the run must stop");
    // Typed: a caller matches the interruption, how much was finished and where it is kept.
    match err.root() {
        capsimo::Error::Interrupted {
            finished,
            total,
            kept_in: Some(journal),
            ..
        } => assert!(
            *finished >= 2 && finished < total && journal.starts_with(dir.path()),
            "{err}"
        ),
        other => panic!("not an Interrupted error: {other:?}"),
    }
    assert!(err.is_interrupted());
    let e = err.to_string();
    assert!(e.contains("interrupted") && e.contains("resume"), "{e}");
    let kept = journal_lines(dir.path());
    assert!((2..5).contains(&kept), "{kept} chains kept");
    // A process killed while writing leaves half a line: it is dropped, not fatal.
    let journal = walk(dir.path())
        .into_iter()
        .find(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .unwrap();
    let mut text = std::fs::read_to_string(&journal).unwrap();
    text.push_str("{\"chain\":{\"gear_ind");
    std::fs::write(&journal, text).unwrap();

    let resumed = run(Some(dir.path()), &Silent).unwrap();
    let r0 = &resumed.report.maps[0].rounds[0];
    assert_eq!(
        r0.chains_from_journal, kept,
        "finished chains are loaded, not recomputed"
    );
    for kind in ["f_ice", "f_aux", "f_em"] {
        assert_eq!(
            bits(resumed.maps.get(kind).unwrap()),
            bits(reference.maps.get(kind).unwrap()),
            "{kind}"
        );
    }
    // Unchanged second run: everything from the cache, nothing simulated anew.
    let again = run(Some(dir.path()), &Silent).unwrap();
    for m in &again.report.maps {
        assert_eq!(m.rounds[0].chains_from_journal, m.rounds[0].chains_total, "{:?}", m.map);
        assert_eq!(
            bits(again.maps.get(m.map.name()).unwrap()),
            bits(reference.maps.get(m.map.name()).unwrap())
        );
    }
}
