//! The on-disk map cache: a key that hashes everything that shapes the maps
//! (model identity, parameters, grid spec) and the directory layout
//! `<cache_dir>/<key>/<kind>.json`, so a second run of a study skips the
//! simplification.

use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};

use super::native::{read_json, write_json};
use super::set::{MapSet, QuasiStaticMap};
use crate::io::write_atomic;
use crate::model::ModelIdentity;
use crate::{Error, Result};

/// Domain separator and version of the key derivation; bump it when the map
/// generation changes in a way that invalidates old caches.
const KEY_DOMAIN: &str = "capsimo-map-cache/v1";

/// Canonical JSON of any serializable value: object keys sorted, no
/// whitespace, numbers as serde_json writes them (shortest round-trip), NaN
/// and infinities as `null`. Independent of struct field order and of
/// serde_json's `preserve_order` feature.
pub fn canonical_json(value: &impl Serialize) -> Result<String> {
    let v = serde_json::to_value(value).map_err(|e| Error::Serialize {
        what: "the cache key input".into(),
        message: e.to_string(),
    })?;
    let mut out = String::new();
    write_canonical(&v, &mut out);
    Ok(out)
}

fn write_canonical(v: &serde_json::Value, out: &mut String) {
    use serde_json::Value;
    match v {
        Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push(':');
                if let Some(x) = m.get(k) {
                    write_canonical(x, out);
                }
            }
            out.push('}');
        }
        Value::Array(a) => {
            out.push('[');
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_canonical(x, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// The cache key of maps made from `identity` with settings `extra` (detector
/// parameters, grid spec, interface spec, …): lowercase hex SHA-256 of the
/// domain tag, the canonical JSON of the identity and that of `extra`.
pub fn cache_key(identity: &ModelIdentity, extra: &impl Serialize) -> Result<String> {
    let mut h = Sha256::new();
    h.update(KEY_DOMAIN.as_bytes());
    h.update([0u8]);
    h.update(canonical_json(identity)?.as_bytes());
    h.update([0u8]);
    h.update(canonical_json(extra)?.as_bytes());
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// A map cache rooted at a directory: `<root>/<key>/<kind>.json` (native
/// format) plus `<root>/<key>/key.json`, the inputs of the key for humans.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapCache {
    root: PathBuf,
}

fn check_key(key: &str) -> Result<()> {
    if key.is_empty() || !key.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(Error::config(
            "map cache",
            "key",
            format!("'{key}' is not a hex cache key"),
        ));
    }
    Ok(())
}

fn check_kind(kind: &str) -> Result<()> {
    if kind.is_empty()
        || !kind
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
    {
        return Err(Error::config(
            "map cache",
            "kind",
            format!("'{kind}' is not a map kind (lowercase letters, digits, '_')"),
        ));
    }
    Ok(())
}

impl MapCache {
    /// A cache in `root` (created on first store).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        MapCache { root: root.into() }
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `<root>/<key>`.
    pub fn dir(&self, key: &str) -> Result<PathBuf> {
        check_key(key)?;
        Ok(self.root.join(key))
    }

    /// `<root>/<key>/<kind>.json`.
    pub fn map_path(&self, key: &str, kind: &str) -> Result<PathBuf> {
        check_kind(kind)?;
        Ok(self.dir(key)?.join(format!("{kind}.json")))
    }

    /// The cached map, `Ok(None)` if there is none; a corrupt file is an error.
    pub fn load(&self, key: &str, kind: &str) -> Result<Option<QuasiStaticMap>> {
        let p = self.map_path(key, kind)?;
        if !p.exists() {
            return Ok(None);
        }
        read_json(&p).map(Some)
    }

    /// Stores a map under `key` (its `meta.kind` names the file); returns the path.
    pub fn store(&self, key: &str, map: &QuasiStaticMap) -> Result<PathBuf> {
        let p = self.map_path(key, &map.meta.kind)?;
        let dir = self.dir(key)?;
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        write_json(map, &p)?;
        Ok(p)
    }

    /// Writes `<root>/<key>/key.json` with the inputs of the key (for humans
    /// inspecting a cache; never read back).
    pub fn store_key_inputs(&self, key: &str, identity: &ModelIdentity, extra: &impl Serialize) -> Result<PathBuf> {
        let dir = self.dir(key)?;
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let text = format!(
            "{{\"domain\":\"{KEY_DOMAIN}\",\"identity\":{},\"extra\":{}}}\n",
            canonical_json(identity)?,
            canonical_json(extra)?
        );
        let p = dir.join("key.json");
        write_atomic(&p, text.as_bytes())?;
        Ok(p)
    }

    /// All of `kinds` from the cache, or `Ok(None)` if any is missing.
    pub fn load_set(&self, key: &str, kinds: &[&str]) -> Result<Option<MapSet>> {
        let mut set = MapSet::new();
        for kind in kinds {
            match self.load(key, kind)? {
                Some(m) => set.insert(m),
                None => return Ok(None),
            }
        }
        Ok(Some(set))
    }

    /// Stores every map of a set under `key`.
    pub fn store_set(&self, key: &str, set: &MapSet) -> Result<()> {
        for m in set.maps.values() {
            self.store(key, m)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::native::tests::{assert_bit_identical, awkward_map};

    fn id(fp: &str) -> ModelIdentity {
        ModelIdentity {
            name: "builtin:parallel".into(),
            fingerprint: fp.into(),
        }
    }

    #[test]
    fn canonical_json_sorts_keys_at_every_level() {
        #[derive(Serialize)]
        struct A {
            z: u32,
            a: B,
        }
        #[derive(Serialize)]
        struct B {
            y: f64,
            b: Vec<f64>,
        }
        let s = canonical_json(&A {
            z: 1,
            a: B {
                y: 0.1,
                b: vec![f64::NAN, 2.5],
            },
        })
        .unwrap();
        assert_eq!(s, r#"{"a":{"b":[null,2.5],"y":0.1},"z":1}"#);
    }

    #[test]
    fn key_is_stable_hex_and_sensitive_to_every_input() {
        let grid = serde_json::json!({"speed_step_mps": 1.0, "force_step_n": 50.0});
        let k = cache_key(&id("abc"), &grid).unwrap();
        assert_eq!(k.len(), 64);
        assert!(k.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase()));
        // Field order in the input does not matter.
        let reordered = serde_json::json!({"force_step_n": 50.0, "speed_step_mps": 1.0});
        assert_eq!(cache_key(&id("abc"), &reordered).unwrap(), k);
        assert_ne!(cache_key(&id("abd"), &grid).unwrap(), k);
        let finer = serde_json::json!({"speed_step_mps": 0.5, "force_step_n": 50.0});
        assert_ne!(cache_key(&id("abc"), &finer).unwrap(), k);
        // Identity and extra are separated: moving text between them changes the key.
        let a = cache_key(&id("x"), &"y").unwrap();
        let b = cache_key(&id("xy"), &"").unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn cache_layout_store_and_load() {
        let dir = tempfile::tempdir().unwrap();
        let cache = MapCache::new(dir.path().join("cache"));
        let key = cache_key(&id("abc"), &1).unwrap();
        assert!(cache.load(&key, "f_ice").unwrap().is_none());
        let q = awkward_map();
        let p = cache.store(&key, &q).unwrap();
        assert_eq!(p, dir.path().join("cache").join(&key).join("f_ice.json"));
        let back = cache.load(&key, "f_ice").unwrap().unwrap();
        assert_bit_identical(&q.map, &back.map);
        assert!(cache.load_set(&key, &["f_ice", "f_em"]).unwrap().is_none());
        let set = cache.load_set(&key, &["f_ice"]).unwrap().unwrap();
        assert!(set.get("f_ice").is_some());
        let kp = cache.store_key_inputs(&key, &id("abc"), &1).unwrap();
        assert!(std::fs::read_to_string(kp).unwrap().contains("builtin:parallel"));
        assert!(cache.dir("../etc").is_err());
        assert!(cache.map_path(&key, "../x").is_err());
        // A corrupt cached file is an error, not a silent miss.
        std::fs::write(&p, "{").unwrap();
        assert!(cache.load(&key, "f_ice").is_err());
    }
}
