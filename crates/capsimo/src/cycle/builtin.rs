//! The bundled standard cycles: names, aliases and the embedded CSV tables
//! (data/cycles/, sources and licences in data/cycles/SOURCES.md). Embedding
//! keeps the binary self-contained.

use std::path::Path;

use super::{import, nedc, DriveCycle, SpeedUnit};
use crate::{Error, Result};

/// Canonical names of the bundled cycles, in display order.
pub const BUILTIN_NAMES: &[&str] = &[
    "nedc",
    "wltc3b",
    "udds",
    "ftp75",
    "hwfet",
    "us06",
    "artemis_urban",
    "artemis_rural",
    "artemis_motorway_130",
    "artemis_motorway_150",
];

/// Where a bundled cycle comes from.
enum Source {
    /// Built in code from its definition.
    Nedc,
    /// An embedded CSV table: file name (for messages) and text.
    Csv(&'static str, &'static str),
}

struct Entry {
    name: &'static str,
    aliases: &'static [&'static str],
    source: Source,
}

macro_rules! csv {
    ($file:literal) => {
        Source::Csv($file, include_str!(concat!("../../data/cycles/", $file)))
    };
}

const ENTRIES: &[Entry] = &[
    Entry {
        name: "nedc",
        aliases: &[],
        source: Source::Nedc,
    },
    Entry {
        name: "wltc3b",
        aliases: &["wltc_class3b", "wltc"],
        source: csv!("wltc_class3b.csv"),
    },
    Entry {
        name: "udds",
        aliases: &[],
        source: csv!("udds.csv"),
    },
    Entry {
        name: "ftp75",
        aliases: &[],
        source: csv!("ftp75_no_soak.csv"),
    },
    Entry {
        name: "hwfet",
        aliases: &[],
        source: csv!("hwfet.csv"),
    },
    Entry {
        name: "us06",
        aliases: &[],
        source: csv!("us06.csv"),
    },
    Entry {
        name: "artemis_urban",
        aliases: &[],
        source: csv!("artemis_urban.csv"),
    },
    Entry {
        name: "artemis_rural",
        aliases: &[],
        source: csv!("artemis_rural.csv"),
    },
    Entry {
        name: "artemis_motorway_130",
        aliases: &[],
        source: csv!("artemis_motorway_130.csv"),
    },
    Entry {
        name: "artemis_motorway_150",
        aliases: &[],
        source: csv!("artemis_motorway_150.csv"),
    },
];

/// Lower case, `-` and spaces read as `_`, so `WLTC-Class3b` finds `wltc_class3b`.
fn normalise(name: &str) -> String {
    name.trim()
        .chars()
        .map(|c| match c {
            '-' | ' ' => '_',
            c => c.to_ascii_lowercase(),
        })
        .collect()
}

fn find(name: &str) -> Option<&'static Entry> {
    let key = normalise(name);
    ENTRIES
        .iter()
        .find(|e| e.name == key || e.aliases.iter().any(|a| *a == key))
}

/// True when `name` is a bundled cycle name or alias.
pub(super) fn is_builtin(name: &str) -> bool {
    find(name).is_some()
}

/// Loads a bundled cycle by name or alias; the cycle carries its canonical name.
pub(super) fn load(name: &str) -> Result<DriveCycle> {
    let entry = find(name).ok_or_else(|| Error::UnknownCycle {
        name: name.to_string(),
        known: BUILTIN_NAMES.join(", "),
    })?;
    let mut cycle = match entry.source {
        Source::Nedc => nedc::build(),
        Source::Csv(file, text) => {
            let origin = Path::new("<built-in>").join(file);
            import::parse(text, &origin, Some(SpeedUnit::Mps))?
        }
    };
    cycle.name = entry.name.to_string();
    Ok(cycle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_loads_and_is_valid() {
        assert_eq!(ENTRIES.len(), BUILTIN_NAMES.len());
        for (e, n) in ENTRIES.iter().zip(BUILTIN_NAMES) {
            assert_eq!(e.name, *n);
            let c = load(n).unwrap();
            assert_eq!(c.name, *n);
            c.validate().unwrap();
            assert_eq!(c.speed_mps[0], 0.0, "{n} starts at rest");
            assert_eq!(*c.speed_mps.last().unwrap(), 0.0, "{n} ends at rest");
        }
    }

    #[test]
    fn wltc_phase_distances_match_gtr15() {
        let c = load("wltc3b").unwrap();
        let km = |a: usize, b: usize| (a..b).map(|i| 0.5 * (c.speed_mps[i] + c.speed_mps[i + 1])).sum::<f64>() / 1000.0;
        // Low, Medium, High, Extra High phase ends at 589, 1022, 1477, 1800 s.
        for ((a, b), want) in [(0, 589), (589, 1022), (1022, 1477), (1477, 1800)]
            .into_iter()
            .zip([3.095, 4.756, 7.162, 8.254])
        {
            assert!((km(a, b) - want).abs() < 0.0006, "phase {a}..{b}: {} km", km(a, b));
        }
    }

    #[test]
    fn aliases_and_case_resolve() {
        for a in ["WLTC", "wltc_class3b", "Wltc-Class3b", " wltc3b "] {
            assert_eq!(load(a).unwrap().name, "wltc3b");
        }
        assert_eq!(load("NEDC").unwrap().name, "nedc");
        assert_eq!(load("Artemis-Motorway-130").unwrap().name, "artemis_motorway_130");
    }

    #[test]
    fn unknown_name_lists_the_known_ones() {
        let e = load("jc08").unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::UnknownCycle { .. }));
        assert!(msg.contains("'jc08'"), "{msg}");
        for n in BUILTIN_NAMES {
            assert!(msg.contains(n), "{msg}");
        }
    }
}
