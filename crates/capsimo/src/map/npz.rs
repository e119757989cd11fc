//! NumPy `.npz` writer and reader for maps: a zip archive of `.npy` (format
//! version 1.0) arrays, one per variable of the shared layout — what
//! `numpy.savez_compressed` would write, readable with `numpy.load` without
//! pickles.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use super::set::QuasiStaticMap;
use super::vars::{from_vars, reorder, to_vars, Var};
use crate::io::write_atomic;
use crate::{Error, Result};

const NPY_MAGIC: &[u8] = b"\x93NUMPY";

/// Largest `.npy` member read [bytes]: a header of up to 64 KiB plus
/// [`crate::map::MAX_POINTS`] values of 8 bytes.
const MAX_MEMBER_BYTES: u64 = (1 << 16) + 8 * crate::map::MAX_POINTS as u64;

/// Encodes a map as `.npz` (deflate-compressed members, fixed timestamps so
/// equal maps give equal bytes).
pub fn write_npz_bytes(q: &QuasiStaticMap) -> Result<Vec<u8>> {
    let vars = to_vars(q)?;
    let zerr = |e: zip::result::ZipError| Error::Serialize {
        what: format!(".npz of map '{}'", q.meta.kind),
        message: e.to_string(),
    };
    let ioerr = |e: std::io::Error| Error::Serialize {
        what: format!(".npz of map '{}'", q.meta.kind),
        message: e.to_string(),
    };
    let mut zw = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    for (name, var) in &vars {
        zw.start_file(format!("{name}.npy"), opts).map_err(zerr)?;
        zw.write_all(&npy_bytes(var)).map_err(ioerr)?;
    }
    Ok(zw.finish().map_err(zerr)?.into_inner())
}

/// Writes a map to `path` as `.npz`.
pub fn write_npz(q: &QuasiStaticMap, path: &Path) -> Result<()> {
    write_atomic(path, &write_npz_bytes(q)?)
}

/// Reads a map from an `.npz` written by [`write_npz`] (or by NumPy with the same variables).
pub fn read_npz(path: &Path) -> Result<QuasiStaticMap> {
    let bytes = crate::io::read_bytes(path, "map")?;
    read_npz_bytes(&bytes, path)
}

/// Decodes an `.npz` from memory; `file` names the source in errors.
pub fn read_npz_bytes(bytes: &[u8], file: &Path) -> Result<QuasiStaticMap> {
    let err = |message: String| Error::Parse {
        file: file.to_path_buf(),
        line: 0,
        message,
    };
    let mut za =
        zip::ZipArchive::new(std::io::Cursor::new(bytes)).map_err(|e| err(format!("not a zip/.npz archive: {e}")))?;
    let mut vars = BTreeMap::new();
    for i in 0..za.len() {
        let mut f = za.by_index(i).map_err(|e| err(format!("archive member #{i}: {e}")))?;
        let member = f.name().to_string();
        let Some(name) = member.strip_suffix(".npy") else {
            continue;
        };
        // A member inflates to at most the largest array a map can hold (its
        // header and MAX_POINTS 8-byte values); stop reading past that instead
        // of inflating a forged or corrupt member until memory runs out.
        let cap = MAX_MEMBER_BYTES;
        let mut buf = Vec::new();
        (&mut f)
            .take(cap + 1)
            .read_to_end(&mut buf)
            .map_err(|e| err(format!("member '{member}': {e}")))?;
        if buf.len() as u64 > cap {
            return Err(err(format!(
                "member '{member}' inflates to more than {cap} bytes, more than any map array can hold"
            )));
        }
        let var = parse_npy(&buf).map_err(|m| err(format!("member '{member}': {m}")))?;
        vars.insert(name.to_string(), var);
    }
    from_vars(&vars, file)
}

fn shape_tuple(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// One `.npy` v1.0 file: `<f8` C-order for numbers, `<U{n}` for text.
fn npy_bytes(var: &Var) -> Vec<u8> {
    let (descr, shape, payload) = match var {
        Var::Num { shape, data } => {
            let mut p = Vec::with_capacity(8 * data.len());
            for v in data {
                p.extend_from_slice(&v.to_le_bytes());
            }
            ("<f8".to_string(), shape.clone(), p)
        }
        Var::Text(rows) => {
            let width = rows.iter().map(|r| r.chars().count()).max().unwrap_or(0).max(1);
            let mut p = Vec::with_capacity(4 * width * rows.len());
            for r in rows {
                let mut n = 0;
                for c in r.chars() {
                    p.extend_from_slice(&u32::from(c).to_le_bytes());
                    n += 1;
                }
                for _ in n..width {
                    p.extend_from_slice(&0u32.to_le_bytes());
                }
            }
            (format!("<U{width}"), vec![rows.len()], p)
        }
    };
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}",
        shape_tuple(&shape)
    );
    // Magic (6) + version (2) + length (2) + header, padded with spaces and a
    // final newline to a multiple of 64 bytes (the .npy alignment rule).
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + payload.len());
    out.extend_from_slice(NPY_MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&payload);
    out
}

/// The text after `'key':` in a `.npy` header dict, up to the next top-level comma.
fn header_value<'a>(header: &'a str, key: &str) -> std::result::Result<&'a str, String> {
    let pat = format!("'{key}'");
    let start = header.find(&pat).ok_or_else(|| format!("header has no '{key}'"))? + pat.len();
    let rest = header[start..].trim_start();
    let rest = rest
        .strip_prefix(':')
        .ok_or_else(|| format!("header: no ':' after '{key}'"))?
        .trim_start();
    let mut depth = 0i32;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' => depth += 1,
            ')' => depth -= 1,
            ',' | '}' if depth == 0 => return Ok(rest[..i].trim()),
            _ => {}
        }
    }
    Err(format!("header: unterminated value of '{key}'"))
}

fn parse_npy(b: &[u8]) -> std::result::Result<Var, String> {
    if b.len() < 10 || &b[..6] != NPY_MAGIC {
        return Err("not a .npy array (bad magic)".into());
    }
    let (hlen, hstart): (usize, usize) = match b[6] {
        1 => (usize::from(u16::from_le_bytes([b[8], b[9]])), 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => return Err(format!(".npy format version {v} is not supported")),
    };
    let hend = hstart
        .checked_add(hlen)
        .filter(|&e| e <= b.len())
        .ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(&b[hstart..hend]).map_err(|_| ".npy header is not text")?;
    let descr = header_value(header, "descr")?.trim_matches(|c| c == '\'' || c == '"');
    let fortran = match header_value(header, "fortran_order")? {
        "False" => false,
        "True" => true,
        v => return Err(format!("fortran_order {v} is not True/False")),
    };
    let shape_s = header_value(header, "shape")?;
    let inner = shape_s
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| format!("shape {shape_s} is not a tuple"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("shape {shape_s}: bad dimension '{s}'"))
        })
        .collect::<std::result::Result<Vec<usize>, String>>()?;
    let numel = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .filter(|&n| n <= crate::map::MAX_POINTS)
        .ok_or_else(|| {
            format!(
                "shape {} has more than {} elements, more than any map holds",
                crate::error::quote(shape_s),
                crate::map::MAX_POINTS
            )
        })?;
    let payload = &b[hend..];
    if descr.starts_with('>') {
        return Err(format!(
            "big-endian dtype {} is not supported",
            crate::error::quote(descr)
        ));
    }
    let kind = descr.trim_start_matches(['<', '|', '=']);
    if let Some(w) = kind.strip_prefix('U') {
        let width: usize = w
            .parse()
            .map_err(|_| format!("bad unicode dtype {}", crate::error::quote(descr)))?;
        let needed = numel.checked_mul(width).and_then(|n| n.checked_mul(4));
        if needed != Some(payload.len()) {
            return Err(format!(
                "{} data bytes for {numel} strings of width {width}",
                payload.len()
            ));
        }
        if shape.len() > 1 {
            return Err(format!("text array of shape {shape:?}; expected a vector"));
        }
        let rows = payload
            .chunks(4 * width.max(1))
            .take(numel)
            .map(|chunk| {
                chunk
                    .chunks_exact(4)
                    .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .take_while(|&u| u != 0)
                    .map(|u| char::from_u32(u).unwrap_or('\u{FFFD}'))
                    .collect::<String>()
            })
            .collect();
        return Ok(Var::Text(rows));
    }
    let size = match kind {
        "f8" | "i8" | "u8" => 8,
        "f4" | "i4" | "u4" => 4,
        "i2" | "u2" => 2,
        "i1" | "u1" | "b1" => 1,
        _ => return Err(format!("dtype {} is not supported", crate::error::quote(descr))),
    };
    // numel ≤ MAX_POINTS and size ≤ 8, so the product cannot overflow; checked all the same.
    let needed = numel.checked_mul(size);
    if needed != Some(payload.len()) {
        return Err(format!(
            "{} data bytes for shape {shape:?} of {descr} (needs {})",
            payload.len(),
            needed.map_or("more than usize::MAX".to_string(), |n| n.to_string())
        ));
    }
    let data: Vec<f64> = payload
        .chunks_exact(size)
        .map(|c| {
            let mut a = [0u8; 8];
            a[..size].copy_from_slice(c);
            match kind {
                "f8" => f64::from_le_bytes(a),
                "i8" => i64::from_le_bytes(a) as f64,
                "u8" => u64::from_le_bytes(a) as f64,
                "f4" => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                "i4" => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                "u4" => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
                "i2" => f64::from(i16::from_le_bytes([a[0], a[1]])),
                "u2" => f64::from(u16::from_le_bytes([a[0], a[1]])),
                "i1" => f64::from(a[0] as i8),
                _ => f64::from(a[0]),
            }
        })
        .collect();
    let data = if fortran { reorder(&shape, &data, false) } else { data };
    Ok(Var::Num { shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::native::tests::{assert_bit_identical, awkward_map};

    /// A `.npy` member with `header` (a dict as NumPy writes it) and `payload`.
    fn npy_with(header: &str, payload: &[u8]) -> Vec<u8> {
        let mut out = NPY_MAGIC.to_vec();
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&u16::try_from(header.len()).unwrap().to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(payload);
        out
    }

    /// Byte counts that overflow `usize` (on 23b97d8 `numel * width * 4` and
    /// `numel * size` overflowed: a panic in a debug build, a wrapped count that
    /// matched an empty payload in a release build): errors, never a panic.
    #[test]
    fn byte_counts_that_overflow_are_errors() {
        let text = npy_with(
            "{'descr': '<U2305843009213693952', 'fortran_order': False, 'shape': (2,), }",
            b"",
        );
        let e = parse_npy(&text).unwrap_err();
        assert!(e.contains("data bytes"), "{e}");
        let num = npy_with(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2305843009213693952,), }",
            b"",
        );
        let e = parse_npy(&num).unwrap_err();
        assert!(e.contains("more than any map holds"), "{e}");
        let huge = npy_with(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }",
            b"",
        );
        assert!(parse_npy(&huge).unwrap_err().contains("more than any map holds"));
        // A well-formed small one still reads.
        let ok = npy_with(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }",
            &1.5f64.to_le_bytes(),
        );
        assert!(matches!(parse_npy(&ok).unwrap(), Var::Num { data, .. } if data == vec![1.5]));
    }

    #[test]
    fn npz_round_trip_is_bit_exact_and_deterministic() {
        let q = awkward_map();
        let bytes = write_npz_bytes(&q).unwrap();
        assert!(bytes.starts_with(b"PK"));
        assert_eq!(write_npz_bytes(&q).unwrap(), bytes);
        let back = read_npz_bytes(&bytes, Path::new("f_ice.npz")).unwrap();
        assert_bit_identical(&q.map, &back.map);
        assert_eq!(q.meta, back.meta);
        assert_eq!(q.limits, back.limits);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f_ice.npz");
        write_npz(&q, &p).unwrap();
        assert_bit_identical(&q.map, &read_npz(&p).unwrap().map);
    }

    #[test]
    fn npy_header_is_numpy_v1_and_aligned() {
        let v = Var::Num {
            shape: vec![3, 4, 5],
            data: (0..60).map(f64::from).collect(),
        };
        let b = npy_bytes(&v);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hlen = usize::from(u16::from_le_bytes([b[8], b[9]]));
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(header.starts_with("{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4, 5), }"));
        assert!(header.ends_with('\n'));
        assert_eq!(parse_npy(&b).unwrap(), v);
        let t = Var::Text(vec!["gear".into(), "v_w".into(), "größe".into()]);
        let tb = npy_bytes(&t);
        assert!(std::str::from_utf8(&tb[10..80]).unwrap().contains("'<U5'"));
        assert_eq!(parse_npy(&tb).unwrap(), t);
        let one = Var::Num {
            shape: vec![2],
            data: vec![1.0, 2.0],
        };
        assert!(std::str::from_utf8(&npy_bytes(&one)[10..70]).unwrap().contains("(2,)"));
    }

    #[test]
    fn fortran_order_and_other_dtypes_are_read() {
        // A 2×3 int32 array in Fortran order, as NumPy writes np.asfortranarray(a).
        let mut b = NPY_MAGIC.to_vec();
        b.extend_from_slice(&[1, 0]);
        let mut h = "{'descr': '<i4', 'fortran_order': True, 'shape': (2, 3), }".to_string();
        h.push_str(&" ".repeat((64 - (10 + h.len() + 1) % 64) % 64));
        h.push('\n');
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        // C-order values 0..6 -> column-major order 0,3,1,4,2,5.
        for v in [0i32, 3, 1, 4, 2, 5] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(
            parse_npy(&b).unwrap(),
            Var::Num {
                shape: vec![2, 3],
                data: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
            }
        );
    }

    #[test]
    fn malformed_archives_give_errors() {
        let f = Path::new("bad.npz");
        let e = read_npz_bytes(b"not a zip", f).unwrap_err().to_string();
        assert!(e.contains("bad.npz"), "{e}");
        let bytes = write_npz_bytes(&awkward_map()).unwrap();
        for cut in (0..bytes.len()).step_by(13) {
            assert!(read_npz_bytes(&bytes[..cut], f).is_err(), "cut at {cut}");
        }
        assert!(parse_npy(b"\x93NUMPY\x01\x00\xff\xff{").is_err());
        let v = npy_bytes(&Var::Num {
            shape: vec![4],
            data: vec![1.0; 4],
        });
        assert!(parse_npy(&v[..v.len() - 8]).unwrap_err().contains("data bytes"));
    }

    /// Archives written by `numpy.savez` (stored, zip64 headers) and
    /// `numpy.savez_compressed` read back bit-exactly.
    #[test]
    fn reads_archives_written_by_numpy() {
        let q = awkward_map();
        for (name, bytes) in [
            ("numpy_savez.npz", &include_bytes!("testdata/numpy_savez.npz")[..]),
            (
                "numpy_savez_compressed.npz",
                &include_bytes!("testdata/numpy_savez_compressed.npz")[..],
            ),
        ] {
            let back = read_npz_bytes(bytes, Path::new(name)).unwrap();
            assert_bit_identical(&q.map, &back.map);
            assert_eq!(q.meta, back.meta, "{name}");
        }
    }
}
