//! A model that ends the simulation itself (an FMU's fmi2Terminated) ends the
//! chain it is in, with a note naming the chain, the time and the reason; the
//! chain's finished points are kept (equal to those of a model that goes on)
//! and the rest of it is outside the map. The generation itself succeeds.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use capsimo::model::{
    DynamicModel, InterfaceSpec, ModelError, ModelFactory, ModelIdentity, ModelResult, Powertrain, SavedState,
    SignalInfo,
};
use capsimo::simplify::testmodel::{ToyFactory, ToyParams};
use capsimo::simplify::{generate, Job, Observer, Silent, SimplifyOutcome};
use capsimo::study::SimplifySettings;
use std::sync::Mutex;

/// The toy model, ending the simulation once its time would pass `end_s`.
struct Ending {
    inner: Box<dyn DynamicModel>,
    end_s: f64,
    ended: Option<f64>,
}

impl DynamicModel for Ending {
    fn identity(&self) -> ModelIdentity {
        self.inner.identity()
    }
    fn signals(&self) -> &[SignalInfo] {
        self.inner.signals()
    }
    fn reset(&mut self) -> ModelResult<()> {
        self.ended = None;
        self.inner.reset()
    }
    fn set(&mut self, s: usize, v: f64) -> ModelResult<()> {
        self.inner.set(s, v)
    }
    fn get(&self, s: usize) -> ModelResult<f64> {
        self.inner.get(s)
    }
    fn step(&mut self, dt: f64) -> ModelResult<()> {
        if self.ended.is_some() || self.inner.time() + dt > self.end_s {
            self.ended.get_or_insert(self.inner.time());
            return Err(ModelError::new("the model ended the simulation"));
        }
        self.inner.step(dt)
    }
    fn time(&self) -> f64 {
        self.inner.time()
    }
    fn terminated(&self) -> Option<f64> {
        self.ended
    }
    fn can_save_state(&self) -> bool {
        self.inner.can_save_state()
    }
    fn save_state(&mut self) -> ModelResult<SavedState> {
        self.inner.save_state()
    }
    fn restore_state(&mut self, s: &SavedState) -> ModelResult<()> {
        self.inner.restore_state(s)
    }
}

struct EndingFactory {
    toy: ToyFactory,
    end_s: f64,
}

impl ModelFactory for EndingFactory {
    fn identity(&self) -> ModelIdentity {
        self.toy.identity()
    }
    fn create(&self) -> ModelResult<Box<dyn DynamicModel>> {
        Ok(Box::new(Ending {
            inner: self.toy.create()?,
            end_s: self.end_s,
            ended: None,
        }))
    }
    fn spec(&self) -> InterfaceSpec {
        self.toy.spec()
    }
}

#[derive(Default)]
struct Notes(Mutex<Vec<String>>);

impl Observer for Notes {
    fn note(&self, m: &str) {
        self.0.lock().unwrap().push(m.to_string());
    }
}

fn run(f: &dyn ModelFactory, obs: &dyn Observer) -> SimplifyOutcome {
    let s = SimplifySettings {
        speed_max_mps: 20.0,
        speed_step_mps: 4.0,
        force_max_n: 6000.0,
        force_step_n: 400.0,
        soc_levels: vec![0.45, 0.55],
        threads: 2,
        max_refinements: 0,
        ..SimplifySettings::default()
    };
    let job = Job {
        factory: f,
        powertrain: Powertrain::Parallel,
        cycle: None,
        settings: &s,
        soc_window: (0.4, 0.6),
        cache_dir: None,
        compare_fixed_stop: false,
    };
    generate(&job, obs).unwrap()
}

#[test]
fn a_model_that_ends_the_simulation_ends_its_chain_and_keeps_the_finished_points() {
    let full = run(&ToyFactory::new(ToyParams::default()), &Silent);
    let notes = Notes::default();
    let ending = EndingFactory {
        toy: ToyFactory::new(ToyParams::default()),
        end_s: 120.0,
    };
    let cut = run(&ending, &notes);
    for kind in ["f_ice", "f_em"] {
        let (a, b) = (&full.maps.get(kind).unwrap().map, &cut.maps.get(kind).unwrap().map);
        let (mut kept, mut lost) = (0, 0);
        for p in 0..a.grid().len() {
            let (x, y) = (a.get_at(p, 0).unwrap(), b.get_at(p, 0).unwrap());
            if y.is_nan() {
                lost += usize::from(!x.is_nan());
            } else {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "{kind} point {p}: a kept point is the full run's"
                );
                kept += 1;
            }
        }
        assert!(kept > 0 && lost > 0, "{kind}: {kept} points kept, {lost} lost");
    }
    let notes: Vec<String> = notes
        .0
        .lock()
        .unwrap()
        .iter()
        .filter(|n| n.contains("ended the simulation"))
        .cloned()
        .collect();
    assert!(!notes.is_empty());
    let n = &notes[0];
    assert!(
        n.contains("map, chain gear")
            && n.contains("ended the simulation itself at t = ")
            && n.contains("finished points are kept"),
        "{n}"
    );
    let reported: usize = cut
        .report
        .maps
        .iter()
        .flat_map(|m| &m.rounds)
        .map(|r| r.chains_ended_by_model.len())
        .sum();
    assert_eq!(reported, notes.len(), "every ended chain is in the report");
}
