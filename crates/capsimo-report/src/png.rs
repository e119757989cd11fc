//! The PNG backend: the same figure rasterised in memory (thick lines,
//! filled rectangles, dots, a built-in 5×7 bitmap font so that no system
//! font is needed) and encoded as an 8-bit RGB PNG.

use std::io::Write;

use crate::plot::{draw, Anchor, Canvas, Figure, Font, Rgb, HEIGHT, WIDTH};

/// A raster image, RGB, row-major.
pub struct Raster {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Raster {
    fn new(w: usize, h: usize) -> Self {
        Raster {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: Rgb, a: f64) {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
        let mix = |o: u8, n: u8| (o as f64 * (1.0 - a) + n as f64 * a).round() as u8;
        self.px[i] = mix(self.px[i], c.0);
        self.px[i + 1] = mix(self.px[i + 1], c.1);
        self.px[i + 2] = mix(self.px[i + 2], c.2);
    }

    fn disc(&mut self, cx: f64, cy: f64, r: f64, c: Rgb, a: f64) {
        let r = r.max(0.5);
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
                let cover = (r + 0.5 - d).clamp(0.0, 1.0);
                if cover > 0.0 {
                    self.blend(x, y, c, a * cover);
                }
            }
        }
    }

    /// Pixel (r, g, b) at (x, y), for tests.
    pub fn pixel(&self, x: usize, y: usize) -> (u8, u8, u8) {
        let i = (y * self.w + x) * 3;
        (self.px[i], self.px[i + 1], self.px[i + 2])
    }

    /// Encodes as PNG (colour type 2, 8 bits, zlib-compressed scanlines with filter 0).
    pub fn encode(&self) -> Vec<u8> {
        let mut raw = Vec::with_capacity((self.w * 3 + 1) * self.h);
        for row in self.px.chunks(self.w * 3) {
            raw.push(0);
            raw.extend_from_slice(row);
        }
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        // Writing into a Vec cannot fail.
        let _ = z.write_all(&raw);
        let idat = z.finish().unwrap_or_default();
        let mut out = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(&(self.w as u32).to_be_bytes());
        ihdr.extend_from_slice(&(self.h as u32).to_be_bytes());
        ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"IDAT", &idat);
        chunk(&mut out, b"IEND", &[]);
        out
    }
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let crc = crc32(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// CRC-32 (IEEE, as PNG uses it).
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// 5×7 glyphs, one byte per row, bit 4 = leftmost column.
fn glyph(ch: char) -> [u8; 7] {
    let rows: &str = match ch.to_ascii_uppercase() {
        '0' => "01110 10001 10011 10101 11001 10001 01110",
        '1' => "00100 01100 00100 00100 00100 00100 01110",
        '2' => "01110 10001 00001 00010 00100 01000 11111",
        '3' => "11111 00010 00100 00010 00001 10001 01110",
        '4' => "00010 00110 01010 10010 11111 00010 00010",
        '5' => "11111 10000 11110 00001 00001 10001 01110",
        '6' => "00110 01000 10000 11110 10001 10001 01110",
        '7' => "11111 00001 00010 00100 01000 01000 01000",
        '8' => "01110 10001 10001 01110 10001 10001 01110",
        '9' => "01110 10001 10001 01111 00001 00010 01100",
        'A' => "01110 10001 10001 10001 11111 10001 10001",
        'B' => "11110 10001 10001 11110 10001 10001 11110",
        'C' => "01110 10001 10000 10000 10000 10001 01110",
        'D' => "11100 10010 10001 10001 10001 10010 11100",
        'E' => "11111 10000 10000 11110 10000 10000 11111",
        'F' => "11111 10000 10000 11110 10000 10000 10000",
        'G' => "01110 10001 10000 10111 10001 10001 01111",
        'H' => "10001 10001 10001 11111 10001 10001 10001",
        'I' => "01110 00100 00100 00100 00100 00100 01110",
        'J' => "00111 00010 00010 00010 00010 10010 01100",
        'K' => "10001 10010 10100 11000 10100 10010 10001",
        'L' => "10000 10000 10000 10000 10000 10000 11111",
        'M' => "10001 11011 10101 10101 10001 10001 10001",
        'N' => "10001 10001 11001 10101 10011 10001 10001",
        'O' => "01110 10001 10001 10001 10001 10001 01110",
        'P' => "11110 10001 10001 11110 10000 10000 10000",
        'Q' => "01110 10001 10001 10001 10101 10010 01101",
        'R' => "11110 10001 10001 11110 10100 10010 10001",
        'S' => "01111 10000 10000 01110 00001 00001 11110",
        'T' => "11111 00100 00100 00100 00100 00100 00100",
        'U' => "10001 10001 10001 10001 10001 10001 01110",
        'V' => "10001 10001 10001 10001 10001 01010 00100",
        'W' => "10001 10001 10001 10101 10101 10101 01010",
        'X' => "10001 10001 01010 00100 01010 10001 10001",
        'Y' => "10001 10001 10001 01010 00100 00100 00100",
        'Z' => "11111 00001 00010 00100 01000 10000 11111",
        '.' => "00000 00000 00000 00000 00000 01100 01100",
        ',' => "00000 00000 00000 00000 01100 00100 01000",
        '-' | '–' | '—' | '−' => "00000 00000 00000 11111 00000 00000 00000",
        '+' => "00000 00100 00100 11111 00100 00100 00000",
        '%' => "11000 11001 00010 00100 01000 10011 00011",
        '/' => "00000 00001 00010 00100 01000 10000 00000",
        '(' => "00010 00100 01000 01000 01000 00100 00010",
        ')' => "01000 00100 00010 00010 00010 00100 01000",
        '[' => "01110 01000 01000 01000 01000 01000 01110",
        ']' => "01110 00010 00010 00010 00010 00010 01110",
        ':' => "00000 01100 01100 00000 01100 01100 00000",
        '=' => "00000 00000 11111 00000 11111 00000 00000",
        '_' => "00000 00000 00000 00000 00000 00000 11111",
        '<' => "00010 00100 01000 10000 01000 00100 00010",
        '>' => "01000 00100 00010 00001 00010 00100 01000",
        '*' => "00000 00100 10101 01110 10101 00100 00000",
        '&' => "01100 10010 10100 01000 10101 10010 01101",
        '·' => "00000 00000 00000 01100 01100 00000 00000",
        '²' => "01100 10010 00100 01000 11110 00000 00000",
        'Η' | 'η' => "00000 00000 10110 11001 10001 10001 00001",
        'Γ' | 'γ' => "00000 00000 10001 01010 00100 01010 00100",
        'Ṁ' | 'ṁ' => "00100 00000 11010 10101 10101 10001 10001",
        ' ' => "00000 00000 00000 00000 00000 00000 00000",
        _ => "01110 10001 00001 00010 00100 00000 00100",
    };
    let mut g = [0u8; 7];
    for (i, r) in rows.split(' ').enumerate().take(7) {
        g[i] = u8::from_str_radix(r, 2).unwrap_or(0);
    }
    g
}

impl Canvas for Raster {
    fn size(&self) -> (f64, f64) {
        (self.w as f64, self.h as f64)
    }
    fn polyline(&mut self, pts: &[(f64, f64)], color: Rgb, width: f64, dashed: bool) {
        let r = width / 2.0;
        let mut run = 0.0f64;
        for w in pts.windows(2) {
            let ((x0, y0), (x1, y1)) = (w[0], w[1]);
            let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
            let n = (len * 2.0).ceil().max(1.0) as usize;
            for i in 0..=n {
                let f = i as f64 / n as f64;
                if dashed && (run + f * len) % 10.0 > 6.0 {
                    continue;
                }
                self.disc(x0 + f * (x1 - x0), y0 + f * (y1 - y0), r, color, 1.0);
            }
            run += len;
        }
    }
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: Rgb) {
        let (x0, x1) = (x.round() as i64, (x + w).round().max(x.round() + 1.0) as i64);
        let (y0, y1) = (y.round() as i64, (y + h).round().max(y.round() + 1.0) as i64);
        for yy in y0.max(0)..y1.min(self.h as i64) {
            for xx in x0.max(0)..x1.min(self.w as i64) {
                self.blend(xx, yy, fill, 1.0);
            }
        }
    }
    fn dot(&mut self, x: f64, y: f64, r: f64, fill: Rgb) {
        self.disc(x, y, r, fill, 0.7);
    }
    fn text(&mut self, x: f64, y: f64, s: &str, font: Font) {
        let (size, anchor, vertical, color) = (font.size, font.anchor, font.vertical, font.color);
        let scale = if size >= 14.0 { 2 } else { 1 } as i64;
        let adv = 6 * scale;
        let width = s.chars().count() as i64 * adv;
        let off = match anchor {
            Anchor::Start => 0,
            Anchor::Middle => -width / 2,
            Anchor::End => -width,
        };
        let (bx, by) = (x.round() as i64, y.round() as i64);
        for (ci, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (1 << (4 - col)) == 0 {
                        continue;
                    }
                    for sy in 0..scale {
                        for sx in 0..scale {
                            // Along the text (u) and up from the baseline (v).
                            let u = off + ci as i64 * adv + col * scale + sx;
                            let v = (7 - row as i64) * scale - sy;
                            let (px, py) = if vertical { (bx - v, by - u) } else { (bx + u, by - v) };
                            self.blend(px, py, color, 1.0);
                        }
                    }
                }
            }
        }
    }
}

/// Rasterises a figure.
pub fn rasterize(fig: &Figure) -> Raster {
    let mut r = Raster::new(WIDTH as usize, HEIGHT as usize);
    draw(fig, &mut r);
    r
}

/// The figure as PNG bytes.
pub fn to_png(fig: &Figure) -> Vec<u8> {
    rasterize(fig).encode()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{Series, Style};

    #[test]
    fn crc_matches_the_png_reference() {
        // CRC of the IEND chunk type, a constant of every PNG file.
        assert_eq!(crc32(b"IEND"), 0xae42_6082);
    }

    #[test]
    fn png_has_signature_and_drawn_pixels() {
        let mut f = Figure::new("t", "Title 1", "x", "y");
        f.series
            .push(Series::new("a", vec![0.0, 1.0], vec![0.0, 1.0], Style::Line));
        let r = rasterize(&f);
        let bytes = r.encode();
        assert_eq!(&bytes[..8], &[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a]);
        assert_eq!(&bytes[bytes.len() - 8..bytes.len() - 4], b"IEND");
        let non_white = (0..r.h)
            .flat_map(|y| (0..r.w).map(move |x| (x, y)))
            .filter(|&(x, y)| r.pixel(x, y) != (255, 255, 255))
            .count();
        assert!(non_white > 1000, "{non_white}");
    }
}
