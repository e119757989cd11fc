//! MATLAB Level 5 MAT-file writer and reader for maps, written from the public
//! MAT-file format description (128-byte header, tagged data elements,
//! `miMATRIX` arrays in column-major order). The reader understands what the
//! writer produces plus what MATLAB's own `save` makes of it after a
//! load/modify/save cycle (small data elements, integer-compressed numeric
//! data, `miCOMPRESSED` zlib elements of `-v7` files).

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use super::set::QuasiStaticMap;
use super::vars::{from_vars, reorder, to_vars, Var};
use crate::io::write_atomic;
use crate::{Error, Result};

// Data types (miXXX) of the MAT-file format.
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

// Array classes (mxXXX_CLASS).
const MX_CHAR: u8 = 4;
const MX_DOUBLE: u8 = 6;
/// Complex flag in the first word of the array flags.
const FLAG_COMPLEX: u32 = 0x0800;

const HEADER_LEN: usize = 128;

/// Encodes a map as a Level 5 MAT-file (see FORMAT.md for the variables).
pub fn write_mat_bytes(q: &QuasiStaticMap) -> Result<Vec<u8>> {
    let vars = to_vars(q)?;
    let mut out = Vec::new();
    let mut text = format!(
        "MATLAB 5.0 MAT-file, Platform: capsimo, Created by: capsimo {} (map '{}')",
        env!("CARGO_PKG_VERSION"),
        q.meta.kind
    )
    .into_bytes();
    text.truncate(116);
    text.resize(116, b' ');
    out.extend_from_slice(&text);
    out.extend_from_slice(&[0u8; 8]); // no subsystem data
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for (name, var) in &vars {
        write_matrix(&mut out, name, var)?;
    }
    Ok(out)
}

/// Writes a map to `path` as a Level 5 MAT-file.
pub fn write_mat(q: &QuasiStaticMap, path: &Path) -> Result<()> {
    write_atomic(path, &write_mat_bytes(q)?)
}

/// Reads a map from a MAT-file written by [`write_mat`] (or re-saved by MATLAB).
pub fn read_mat(path: &Path) -> Result<QuasiStaticMap> {
    let bytes = crate::io::read_bytes(path, "map")?;
    read_mat_bytes(&bytes, path)
}

/// Decodes a MAT-file from memory; `file` names the source in errors.
pub fn read_mat_bytes(bytes: &[u8], file: &Path) -> Result<QuasiStaticMap> {
    let vars = parse_vars(bytes, file)?;
    from_vars(&vars, file)
}

fn push_tag(out: &mut Vec<u8>, ty: u32, n: usize) -> Result<()> {
    let n = u32::try_from(n).map_err(|_| Error::TooLarge("MAT-file element larger than 4 GiB".into()))?;
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&n.to_le_bytes());
    Ok(())
}

fn pad8(out: &mut Vec<u8>) {
    while out.len() & 7 != 0 {
        out.push(0);
    }
}

fn write_matrix(out: &mut Vec<u8>, name: &str, var: &Var) -> Result<()> {
    let mut body = Vec::new();
    let (class, dims): (u8, Vec<usize>) = match var {
        Var::Num { shape, .. } => {
            let dims = if shape.len() == 1 {
                vec![shape[0], 1]
            } else {
                shape.clone()
            };
            (MX_DOUBLE, dims)
        }
        Var::Text(rows) => {
            let cols = rows.iter().map(|r| r.encode_utf16().count()).max().unwrap_or(0);
            (MX_CHAR, vec![rows.len(), cols])
        }
    };
    // Array flags.
    push_tag(&mut body, MI_UINT32, 8)?;
    body.extend_from_slice(&u32::from(class).to_le_bytes());
    body.extend_from_slice(&0u32.to_le_bytes());
    // Dimensions.
    push_tag(&mut body, MI_INT32, 4 * dims.len())?;
    for d in &dims {
        let d = i32::try_from(*d).map_err(|_| Error::TooLarge(format!("dimension {d} too large for a MAT-file")))?;
        body.extend_from_slice(&d.to_le_bytes());
    }
    pad8(&mut body);
    // Name.
    push_tag(&mut body, MI_INT8, name.len())?;
    body.extend_from_slice(name.as_bytes());
    pad8(&mut body);
    // Real part.
    match var {
        Var::Num { shape, data } => {
            let f = reorder(shape, data, true);
            push_tag(&mut body, MI_DOUBLE, 8 * f.len())?;
            for v in f {
                body.extend_from_slice(&v.to_le_bytes());
            }
        }
        Var::Text(rows) => {
            let (n_rows, cols) = (dims[0], dims[1]);
            let units: Vec<Vec<u16>> = rows
                .iter()
                .map(|r| {
                    let mut u: Vec<u16> = r.encode_utf16().collect();
                    u.resize(cols, u16::from(b' '));
                    u
                })
                .collect();
            push_tag(&mut body, MI_UINT16, 2 * n_rows * cols)?;
            for c in 0..cols {
                for row in &units {
                    body.extend_from_slice(&row[c].to_le_bytes());
                }
            }
        }
    }
    pad8(&mut body);
    push_tag(out, MI_MATRIX, body.len())?;
    out.extend_from_slice(&body);
    Ok(())
}

/// A bounds-checked cursor; every read failure names the byte offset.
struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Offset of `buf` in the file (for messages; 0 inside decompressed data).
    base: usize,
}

/// One data element: type and payload.
struct Element<'a> {
    ty: u32,
    data: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn done(&self) -> bool {
        self.pos >= self.buf.len()
    }

    fn take(&mut self, n: usize, what: &str) -> std::result::Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                format!(
                    "file ends inside {what} at byte {} (needs {n} bytes, {} left)",
                    self.base + self.pos,
                    self.buf.len() - self.pos
                )
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u32(&mut self, what: &str) -> std::result::Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// Reads one element, normal or small format; normal payloads are padded
    /// to 8 bytes except for `miCOMPRESSED`.
    fn element(&mut self, what: &str) -> std::result::Result<Element<'a>, String> {
        let at = self.base + self.pos;
        let first = self.u32(what)?;
        if first >> 16 != 0 {
            let ty = first & 0xFFFF;
            let n = (first >> 16) as usize;
            let payload = self.take(4, what)?;
            if n > 4 {
                return Err(format!("small data element at byte {at} claims {n} > 4 bytes"));
            }
            return Ok(Element {
                ty,
                data: &payload[..n],
                at,
            });
        }
        let ty = first;
        let n = self.u32(what)? as usize;
        let data = self.take(n, what)?;
        if ty != MI_COMPRESSED {
            let pad = (8 - n % 8) % 8;
            // The last element of a file may lack its padding.
            let pad = pad.min(self.buf.len() - self.pos);
            self.pos += pad;
        }
        Ok(Element { ty, data, at })
    }
}

fn parse_vars(bytes: &[u8], file: &Path) -> Result<BTreeMap<String, Var>> {
    let err = |message: String| Error::Parse {
        file: file.to_path_buf(),
        line: 0,
        message,
    };
    if bytes.len() < HEADER_LEN {
        return Err(err(format!(
            "not a MAT-file: {} bytes, the header alone has 128",
            bytes.len()
        )));
    }
    match &bytes[126..128] {
        b"IM" => {}
        b"MI" => return Err(err("big-endian MAT-files are not supported".into())),
        _ => return Err(err("not a Level 5 MAT-file (no endian indicator at byte 126)".into())),
    }
    let version = u16::from_le_bytes([bytes[124], bytes[125]]);
    if version != 0x0100 {
        return Err(err(format!(
            "MAT-file version {version:#06x} is not Level 5 (0x0100); v7.3 (HDF5) files are not supported"
        )));
    }
    let mut vars = BTreeMap::new();
    let mut cur = Cursor {
        buf: bytes,
        pos: HEADER_LEN,
        base: 0,
    };
    parse_elements(&mut cur, &mut vars, true).map_err(err)?;
    Ok(vars)
}

fn parse_elements(
    cur: &mut Cursor<'_>,
    vars: &mut BTreeMap<String, Var>,
    allow_compressed: bool,
) -> std::result::Result<(), String> {
    while !cur.done() {
        let el = cur.element("a data element")?;
        match el.ty {
            MI_MATRIX => {
                if let Some((name, var)) = parse_matrix(&el)? {
                    vars.insert(name, var);
                }
            }
            MI_COMPRESSED if allow_compressed => {
                // Inflate at most what a map can hold (MAX_POINTS values of 8 bytes
                // plus headers), not whatever a forged stream expands to.
                let cap = 8 * crate::map::MAX_POINTS as u64 + (1 << 16);
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(el.data)
                    .take(cap + 1)
                    .read_to_end(&mut inflated)
                    .map_err(|e| format!("compressed element at byte {}: {e}", el.at))?;
                if inflated.len() as u64 > cap {
                    return Err(format!(
                        "compressed element at byte {} inflates to more than {cap} bytes, more than any map holds",
                        el.at
                    ));
                }
                let mut inner = Cursor {
                    buf: &inflated,
                    pos: 0,
                    base: 0,
                };
                parse_elements(&mut inner, vars, false)
                    .map_err(|e| format!("in the compressed element at byte {}: {e}", el.at))?;
            }
            _ => {} // not a variable (or nested compression): ignore
        }
    }
    Ok(())
}

/// Parses an `miMATRIX`; `None` for classes a map never uses (cell, struct, sparse, …).
fn parse_matrix(el: &Element<'_>) -> std::result::Result<Option<(String, Var)>, String> {
    let mut c = Cursor {
        buf: el.data,
        pos: 0,
        base: el.at + 8,
    };
    let flags = c.element("array flags")?;
    if flags.ty != MI_UINT32 || flags.data.len() < 4 {
        return Err(format!("array at byte {}: malformed array flags", el.at));
    }
    let word = u32::from_le_bytes([flags.data[0], flags.data[1], flags.data[2], flags.data[3]]);
    let class = (word & 0xFF) as u8;
    let dims_el = c.element("dimensions")?;
    let dims: Vec<usize> = numbers(dims_el.ty, dims_el.data)
        .ok_or_else(|| format!("array at byte {}: malformed dimensions", el.at))?
        .into_iter()
        .map(|d| if d >= 0.0 { d as usize } else { usize::MAX })
        .collect();
    if dims.contains(&usize::MAX) {
        return Err(format!("array at byte {}: negative dimension", el.at));
    }
    let name_el = c.element("array name")?;
    let name = String::from_utf8_lossy(name_el.data).into_owned();
    let numel = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    let Some(numel) = numel else {
        return Err(format!("variable '{name}': dimensions {dims:?} overflow"));
    };
    let is_numeric = (MX_DOUBLE..=15).contains(&class);
    if class != MX_CHAR && !is_numeric {
        return Ok(None);
    }
    if word & FLAG_COMPLEX != 0 {
        return Err(format!("variable '{name}' is complex; maps are real"));
    }
    let real = c.element("real part")?;
    if class == MX_CHAR {
        let units = char_units(real.ty, real.data).ok_or_else(|| format!("variable '{name}': malformed char data"))?;
        if units.len() != numel {
            return Err(format!(
                "variable '{name}': {} characters for dimensions {dims:?}",
                units.len()
            ));
        }
        let rows = dims.first().copied().unwrap_or(0);
        let cols = numel.checked_div(rows).unwrap_or(0);
        let text = (0..rows)
            .map(|r| {
                let row: Vec<u32> = (0..cols).map(|k| units[r + k * rows]).collect();
                decode_units(real.ty, &row).trim_end_matches([' ', '\0']).to_string()
            })
            .collect();
        return Ok(Some((name, Var::Text(text))));
    }
    let data = numbers(real.ty, real.data).ok_or_else(|| format!("variable '{name}': malformed numeric data"))?;
    if data.len() != numel {
        return Err(format!(
            "variable '{name}': {} values for dimensions {dims:?}",
            data.len()
        ));
    }
    let data = reorder(&dims, &data, false);
    Ok(Some((name, Var::Num { shape: dims, data })))
}

/// Numeric payload of any numeric miType as f64 (None if the length does not fit the type).
fn numbers(ty: u32, b: &[u8]) -> Option<Vec<f64>> {
    fn conv<const N: usize>(b: &[u8], f: impl Fn([u8; N]) -> f64) -> Option<Vec<f64>> {
        let chunks = b.chunks_exact(N);
        if !chunks.remainder().is_empty() {
            return None;
        }
        Some(
            chunks
                .map(|c| {
                    let mut a = [0u8; N];
                    a.copy_from_slice(c);
                    f(a)
                })
                .collect(),
        )
    }
    match ty {
        MI_INT8 => conv::<1>(b, |a| f64::from(i8::from_le_bytes(a))),
        MI_UINT8 => conv::<1>(b, |a| f64::from(a[0])),
        MI_INT16 => conv::<2>(b, |a| f64::from(i16::from_le_bytes(a))),
        MI_UINT16 => conv::<2>(b, |a| f64::from(u16::from_le_bytes(a))),
        MI_INT32 => conv::<4>(b, |a| f64::from(i32::from_le_bytes(a))),
        MI_UINT32 => conv::<4>(b, |a| f64::from(u32::from_le_bytes(a))),
        MI_SINGLE => conv::<4>(b, |a| f64::from(f32::from_le_bytes(a))),
        MI_DOUBLE => conv::<8>(b, f64::from_le_bytes),
        MI_INT64 => conv::<8>(b, |a| i64::from_le_bytes(a) as f64),
        MI_UINT64 => conv::<8>(b, |a| u64::from_le_bytes(a) as f64),
        _ => None,
    }
}

/// Code units of char data (UTF-16 units, UTF-8 bytes or UTF-32 scalars).
fn char_units(ty: u32, b: &[u8]) -> Option<Vec<u32>> {
    match ty {
        MI_UINT16 | MI_UTF16 if b.len() & 1 == 0 => Some(
            b.chunks_exact(2)
                .map(|c| u32::from(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        ),
        MI_UINT8 | MI_UTF8 | MI_INT8 => Some(b.iter().map(|&x| u32::from(x)).collect()),
        MI_UTF32 | MI_UINT32 if b.len() & 3 == 0 => Some(
            b.chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        ),
        _ => None,
    }
}

fn decode_units(ty: u32, units: &[u32]) -> String {
    match ty {
        MI_UINT16 | MI_UTF16 => {
            let u: Vec<u16> = units.iter().map(|&x| x as u16).collect();
            String::from_utf16_lossy(&u)
        }
        MI_UINT8 | MI_UTF8 | MI_INT8 => {
            let b: Vec<u8> = units.iter().map(|&x| x as u8).collect();
            String::from_utf8_lossy(&b).into_owned()
        }
        _ => units.iter().map(|&x| char::from_u32(x).unwrap_or('\u{FFFD}')).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::native::tests::{assert_bit_identical, awkward_map};
    use std::io::Write;

    #[test]
    fn mat_round_trip_is_bit_exact() {
        let q = awkward_map();
        let bytes = write_mat_bytes(&q).unwrap();
        assert_eq!(&bytes[126..128], b"IM");
        assert!(bytes.starts_with(b"MATLAB 5.0 MAT-file"));
        assert_eq!(bytes.len() % 8, 0);
        let back = read_mat_bytes(&bytes, Path::new("f_ice.mat")).unwrap();
        assert_bit_identical(&q.map, &back.map);
        assert_eq!(q.meta, back.meta);
        assert_eq!(q.limits, back.limits);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f_ice.mat");
        write_mat(&q, &p).unwrap();
        assert_bit_identical(&q.map, &read_mat(&p).unwrap().map);
    }

    /// Hand-check of the layout MATLAB relies on: the output is stored
    /// column-major with dims [n_gear, n_v, n_F], so element (g, v, F) of the
    /// MATLAB array is the map's value at that multi-index.
    #[test]
    fn output_array_is_column_major_with_grid_dims() {
        let q = awkward_map();
        let bytes = write_mat_bytes(&q).unwrap();
        let vars = parse_vars(&bytes, Path::new("x.mat")).unwrap();
        let Var::Num { shape, data } = &vars["mdot_f"] else {
            panic!("mdot_f not numeric")
        };
        assert_eq!(shape, &vec![3, 4, 5]);
        // parse_vars returns C order; check against the raw column-major bytes too.
        let raw = find_double_payload(&bytes, "mdot_f");
        let (i, j, k) = (2usize, 1usize, 3usize);
        let col_major = raw[i + 3 * j + 12 * k];
        let want = q.map.get(0, &[i, j, k]).unwrap();
        assert!(col_major.to_bits() == want.to_bits() || (col_major.is_nan() && want.is_nan()));
        assert_eq!(data[i * 20 + j * 5 + k].to_bits(), want.to_bits());
        let Var::Text(names) = &vars["capsimo_axis_names"] else {
            panic!()
        };
        assert_eq!(names, &vec!["gear".to_string(), "v_w".into(), "f_w".into()]);
    }

    /// Finds the miDOUBLE payload of variable `name` by scanning the file.
    fn find_double_payload(bytes: &[u8], name: &str) -> Vec<f64> {
        let pos = bytes.windows(name.len()).position(|w| w == name.as_bytes()).unwrap();
        let start = (pos + name.len()).div_ceil(8) * 8;
        let ty = u32::from_le_bytes(bytes[start..start + 4].try_into().unwrap());
        assert_eq!(ty, MI_DOUBLE);
        let n = u32::from_le_bytes(bytes[start + 4..start + 8].try_into().unwrap()) as usize;
        bytes[start + 8..start + 8 + n]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    #[test]
    fn reads_compressed_elements_as_matlab_v7_writes_them() {
        let q = awkward_map();
        let plain = write_mat_bytes(&q).unwrap();
        let mut out = plain[..HEADER_LEN].to_vec();
        let mut cur = Cursor {
            buf: &plain,
            pos: HEADER_LEN,
            base: 0,
        };
        while !cur.done() {
            let start = cur.pos;
            cur.element("x").unwrap();
            let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
            enc.write_all(&plain[start..cur.pos]).unwrap();
            let z = enc.finish().unwrap();
            out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
            out.extend_from_slice(&(z.len() as u32).to_le_bytes());
            out.extend_from_slice(&z);
        }
        let back = read_mat_bytes(&out, Path::new("v7.mat")).unwrap();
        assert_bit_identical(&q.map, &back.map);
    }

    #[test]
    fn small_elements_and_integer_data_are_understood() {
        // A 2×1 uint8 variable named "ab" in small-element form for the name.
        let mut body = Vec::new();
        push_tag(&mut body, MI_UINT32, 8).unwrap();
        body.extend_from_slice(&9u32.to_le_bytes()); // mxUINT8_CLASS
        body.extend_from_slice(&0u32.to_le_bytes());
        push_tag(&mut body, MI_INT32, 8).unwrap();
        body.extend_from_slice(&2i32.to_le_bytes());
        body.extend_from_slice(&1i32.to_le_bytes());
        body.extend_from_slice(&(MI_INT8 | (2 << 16)).to_le_bytes());
        body.extend_from_slice(b"ab\0\0");
        body.extend_from_slice(&(MI_UINT8 | (2 << 16)).to_le_bytes());
        body.extend_from_slice(&[7, 250, 0, 0]);
        let mut file = vec![b' '; 124];
        file.extend_from_slice(&0x0100u16.to_le_bytes());
        file.extend_from_slice(b"IM");
        push_tag(&mut file, MI_MATRIX, body.len()).unwrap();
        file.extend_from_slice(&body);
        let vars = parse_vars(&file, Path::new("s.mat")).unwrap();
        assert_eq!(
            vars["ab"],
            Var::Num {
                shape: vec![2, 1],
                data: vec![7.0, 250.0]
            }
        );
    }

    #[test]
    fn malformed_files_give_errors_not_panics() {
        let bytes = write_mat_bytes(&awkward_map()).unwrap();
        let f = Path::new("bad.mat");
        for cut in (0..bytes.len()).step_by(7) {
            let r = read_mat_bytes(&bytes[..cut], f);
            assert!(r.is_err(), "truncated at {cut} should fail");
            assert!(r.unwrap_err().to_string().contains("bad.mat"));
        }
        let mut be = bytes.clone();
        be[126..128].copy_from_slice(b"MI");
        assert!(read_mat_bytes(&be, f).unwrap_err().to_string().contains("big-endian"));
        let mut garbage = bytes.clone();
        for b in garbage[200..400].iter_mut() {
            *b = 0xFF;
        }
        assert!(read_mat_bytes(&garbage, f).is_err());
        // A valid MAT-file that is not a capsimo map.
        let mut other = bytes[..HEADER_LEN].to_vec();
        write_matrix(
            &mut other,
            "x",
            &Var::Num {
                shape: vec![1],
                data: vec![1.0],
            },
        )
        .unwrap();
        let e = read_mat_bytes(&other, f).unwrap_err().to_string();
        assert!(e.contains("not a capsimo map"), "{e}");
    }

    /// Files re-saved by SciPy's `savemat` (plain and compressed) read back bit-exactly.
    #[test]
    fn reads_files_written_by_scipy() {
        let q = awkward_map();
        for (name, bytes) in [
            ("scipy_savemat.mat", &include_bytes!("testdata/scipy_savemat.mat")[..]),
            (
                "scipy_savemat_compressed.mat",
                &include_bytes!("testdata/scipy_savemat_compressed.mat")[..],
            ),
        ] {
            let back = read_mat_bytes(bytes, Path::new(name)).unwrap();
            assert_bit_identical(&q.map, &back.map);
            assert_eq!(q.meta, back.meta, "{name}");
            assert_eq!(q.limits, back.limits, "{name}");
        }
    }
}
