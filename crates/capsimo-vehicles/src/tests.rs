//! Physics sanity tests of the built-in vehicles through the black-box boundary.

use super::*;
use capsimo::model::DynamicModel;

fn idx(m: &dyn DynamicModel, name: &str) -> usize {
    m.signal_index(name).unwrap_or_else(|| panic!("no signal {name}"))
}

/// Drive at constant reference `v` for `t` seconds; returns the model.
pub(crate) fn cruise(name: &str, v: f64, t: f64) -> Box<dyn DynamicModel> {
    let mut m = builtin(name, None).unwrap();
    let sr = idx(m.as_ref(), "speed_ref");
    m.set(sr, v).unwrap();
    let n = (t / 0.1).round() as usize;
    for _ in 0..n {
        m.step(0.1).unwrap();
    }
    m
}

#[test]
fn conventional_reaches_and_holds_speed() {
    let m = cruise("conventional", 50.0 / 3.6, 60.0);
    let v = m.get(idx(m.as_ref(), "wheel_speed")).unwrap();
    assert!((v - 50.0 / 3.6).abs() < 0.2, "v = {v}");
}
