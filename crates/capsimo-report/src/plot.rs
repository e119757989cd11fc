//! Figures as data (line/step/point series, a heat map, bars) and their
//! layout onto a backend-neutral [`Canvas`], so that the SVG and the PNG of a
//! figure are drawn by the same code.

/// An RGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// `#rrggbb`.
    pub fn hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.0, self.1, self.2)
    }
}

/// Colours of the series, in order (colour-blind friendly, Okabe–Ito).
pub const PALETTE: [Rgb; 7] = [
    Rgb(0, 114, 178),
    Rgb(213, 94, 0),
    Rgb(0, 158, 115),
    Rgb(204, 121, 167),
    Rgb(230, 159, 0),
    Rgb(86, 180, 233),
    Rgb(0, 0, 0),
];

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Straight segments between points.
    Line,
    /// Dashed segments.
    Dashed,
    /// Zero-order hold (value held until the next x).
    Step,
    /// Dots only.
    Points,
}

/// One series of a figure. Non-finite points are skipped (they break a line).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub style: Style,
    /// Colour; None = next in [`PALETTE`].
    pub color: Option<Rgb>,
}

impl Series {
    /// A series with the palette colour.
    pub fn new(name: impl Into<String>, x: Vec<f64>, y: Vec<f64>, style: Style) -> Self {
        Series {
            name: name.into(),
            x,
            y,
            style,
            color: None,
        }
    }
}

/// A heat map on a rectilinear grid: `z[j * x.len() + i]` at (x[i], y[j]);
/// NaN cells are left blank.
#[derive(Debug, Clone, PartialEq)]
pub struct Heat {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub z: Vec<f64>,
    /// Label of the colour bar.
    pub label: String,
}

/// Vertical bars: `values[i]` over the interval [edges[i], edges[i+1]].
#[derive(Debug, Clone, PartialEq)]
pub struct Bars {
    pub edges: Vec<f64>,
    /// One vector per group (drawn side by side within each interval), with its name.
    pub groups: Vec<(String, Vec<f64>)>,
}

/// A figure: axes, series, optionally a heat map under them or bars.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File stem (`soc`, `forces`, ...): letters, digits, `-` and `_` only.
    pub id: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub heat: Option<Heat>,
    pub bars: Option<Bars>,
    /// Caption shown under the figure in the report.
    pub caption: String,
}

impl Figure {
    /// An empty figure with labels.
    pub fn new(id: &str, title: &str, x_label: &str, y_label: &str) -> Self {
        Figure {
            id: id.to_string(),
            title: title.to_string(),
            x_label: x_label.to_string(),
            y_label: y_label.to_string(),
            series: Vec::new(),
            heat: None,
            bars: None,
            caption: String::new(),
        }
    }
}

/// Horizontal anchoring of text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    Start,
    Middle,
    End,
}

/// How a text is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Font {
    /// Size [px].
    pub size: f64,
    pub anchor: Anchor,
    /// Rotated by −90° (reading upwards).
    pub vertical: bool,
    pub color: Rgb,
}

fn font(size: f64, anchor: Anchor, vertical: bool) -> Font {
    Font {
        size,
        anchor,
        vertical,
        color: INK,
    }
}

/// What a backend must draw. Coordinates are pixels, y downwards.
pub trait Canvas {
    fn size(&self) -> (f64, f64);
    fn polyline(&mut self, pts: &[(f64, f64)], color: Rgb, width: f64, dashed: bool);
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: Rgb);
    fn dot(&mut self, x: f64, y: f64, r: f64, fill: Rgb);
    /// Text with its baseline at y; `font.vertical` rotates it by −90° around (x, y).
    fn text(&mut self, x: f64, y: f64, s: &str, font: Font);
}

/// Figure size in pixels used by both backends.
pub const WIDTH: f64 = 760.0;
pub const HEIGHT: f64 = 420.0;

const GRID: Rgb = Rgb(225, 225, 225);
const INK: Rgb = Rgb(40, 40, 40);

/// "Nice" tick values covering [lo, hi] (about `n` of them).
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() * step;
    let mut out = Vec::new();
    let mut v = first;
    while v <= hi + step * 1e-9 && out.len() < 50 {
        out.push(if v.abs() < step * 1e-9 { 0.0 } else { v });
        v += step;
    }
    out
}

/// Compact number formatting for tick labels.
pub fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn extent(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        None
    } else if lo == hi {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        Some((lo - d, hi + d))
    } else {
        Some((lo, hi))
    }
}

/// Viridis-like colour map of t in [0, 1].
pub fn colormap(t: f64) -> Rgb {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let p = t * (STOPS.len() - 1) as f64;
    let i = (p.floor() as usize).min(STOPS.len() - 2);
    let w = p - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let m = |x: f64, y: f64| (x + w * (y - x)).round() as u8;
    Rgb(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// Draws a figure onto a canvas.
pub fn draw(fig: &Figure, c: &mut dyn Canvas) {
    let (w, h) = c.size();
    c.rect(0.0, 0.0, w, h, Rgb(255, 255, 255));
    let right_extra = if fig.heat.is_some() { 80.0 } else { 0.0 };
    let (l, r, t, b) = (72.0, w - 20.0 - right_extra - legend_width(fig), 34.0, h - 48.0);
    c.text(w / 2.0, 22.0, &fig.title, font(15.0, Anchor::Middle, false));

    // Data ranges.
    let mut xs: Vec<f64> = fig.series.iter().flat_map(|s| s.x.iter().copied()).collect();
    let mut ys: Vec<f64> = fig.series.iter().flat_map(|s| s.y.iter().copied()).collect();
    if let Some(hm) = &fig.heat {
        xs.extend(hm.x.iter().copied());
        ys.extend(hm.y.iter().copied());
    }
    if let Some(bars) = &fig.bars {
        xs.extend(bars.edges.iter().copied());
        ys.push(0.0);
        ys.extend(bars.groups.iter().flat_map(|g| g.1.iter().copied()));
    }
    let (x0, x1) = extent(xs.into_iter()).unwrap_or((0.0, 1.0));
    let (mut y0, mut y1) = extent(ys.into_iter()).unwrap_or((0.0, 1.0));
    if fig.heat.is_none() {
        let pad = 0.04 * (y1 - y0);
        y0 -= pad;
        y1 += pad;
    }
    let px = |x: f64| l + (x - x0) / (x1 - x0) * (r - l);
    let py = |y: f64| b - (y - y0) / (y1 - y0) * (b - t);

    // Heat map under everything.
    if let Some(hm) = &fig.heat {
        let (z0, z1) = extent(hm.z.iter().copied()).unwrap_or((0.0, 1.0));
        let nx = hm.x.len();
        let half = |v: &[f64], i: usize| -> (f64, f64) {
            let a = if i == 0 { v[0] } else { 0.5 * (v[i - 1] + v[i]) };
            let b = if i + 1 == v.len() {
                v[i]
            } else {
                0.5 * (v[i] + v[i + 1])
            };
            (a, b)
        };
        for j in 0..hm.y.len() {
            for i in 0..nx {
                let z = hm.z.get(j * nx + i).copied().unwrap_or(f64::NAN);
                if !z.is_finite() {
                    continue;
                }
                let (xa, xb) = half(&hm.x, i);
                let (ya, yb) = half(&hm.y, j);
                let (ax, bx) = (px(xa), px(xb));
                let (ay, by) = (py(yb), py(ya));
                c.rect(
                    ax,
                    ay,
                    (bx - ax).max(1.0),
                    (by - ay).max(1.0),
                    colormap((z - z0) / (z1 - z0)),
                );
            }
        }
        // Colour bar.
        let cx = w - 20.0 - right_extra + 18.0;
        let n = 40;
        for k in 0..n {
            let f = k as f64 / n as f64;
            let yy = b - (f + 1.0 / n as f64) * (b - t);
            c.rect(cx, yy, 16.0, (b - t) / n as f64 + 0.5, colormap(f + 0.5 / n as f64));
        }
        for v in ticks(z0, z1, 5) {
            let yy = b - (v - z0) / (z1 - z0) * (b - t);
            c.text(cx + 20.0, yy + 4.0, &fmt_tick(v), font(11.0, Anchor::Start, false));
        }
        c.text(cx + 8.0, b + 17.0, &hm.label, font(11.0, Anchor::Middle, false));
    }

    // Grid and ticks.
    for v in ticks(x0, x1, 8) {
        let x = px(v);
        if fig.heat.is_none() {
            c.polyline(&[(x, t), (x, b)], GRID, 1.0, false);
        }
        c.polyline(&[(x, b), (x, b + 4.0)], INK, 1.0, false);
        c.text(x, b + 17.0, &fmt_tick(v), font(11.0, Anchor::Middle, false));
    }
    for v in ticks(y0, y1, 6) {
        let y = py(v);
        if fig.heat.is_none() {
            c.polyline(&[(l, y), (r, y)], GRID, 1.0, false);
        }
        c.polyline(&[(l - 4.0, y), (l, y)], INK, 1.0, false);
        c.text(l - 7.0, y + 4.0, &fmt_tick(v), font(11.0, Anchor::End, false));
    }
    c.text((l + r) / 2.0, h - 12.0, &fig.x_label, font(12.0, Anchor::Middle, false));
    c.text(16.0, (t + b) / 2.0, &fig.y_label, font(12.0, Anchor::Middle, true));

    // Bars.
    if let Some(bars) = &fig.bars {
        let ng = bars.groups.len().max(1) as f64;
        for (gi, (_, vals)) in bars.groups.iter().enumerate() {
            let col = PALETTE[gi % PALETTE.len()];
            for (i, v) in vals.iter().enumerate() {
                if i + 1 >= bars.edges.len() || !v.is_finite() {
                    continue;
                }
                let (a, bb) = (px(bars.edges[i]), px(bars.edges[i + 1]));
                let bw = (bb - a) / ng;
                let xa = a + gi as f64 * bw;
                let (ya, yb) = (py(v.max(0.0)), py(0.0));
                c.rect(xa + 0.5, ya, (bw - 1.0).max(1.0), (yb - ya).max(0.0), col);
            }
        }
    }

    // Series.
    let mut ci = 0;
    let mut colors = Vec::new();
    for s in &fig.series {
        let col = s.color.unwrap_or_else(|| {
            let c = PALETTE[ci % PALETTE.len()];
            ci += 1;
            c
        });
        colors.push(col);
        let mut seg: Vec<(f64, f64)> = Vec::new();
        let flush = |seg: &mut Vec<(f64, f64)>, c: &mut dyn Canvas| {
            if seg.len() > 1 {
                c.polyline(seg, col, 1.6, s.style == Style::Dashed);
            }
            seg.clear();
        };
        for i in 0..s.x.len().min(s.y.len()) {
            let (x, y) = (s.x[i], s.y[i]);
            if !(x.is_finite() && y.is_finite()) {
                flush(&mut seg, c);
                continue;
            }
            match s.style {
                Style::Points => c.dot(px(x), py(y), 2.8, col),
                Style::Step => {
                    if let Some(&(_, py_prev)) = seg.last() {
                        seg.push((px(x), py_prev));
                    }
                    seg.push((px(x), py(y)));
                }
                Style::Line | Style::Dashed => seg.push((px(x), py(y))),
            }
        }
        flush(&mut seg, c);
    }

    // Frame and legend.
    c.polyline(&[(l, t), (r, t), (r, b), (l, b), (l, t)], INK, 1.0, false);
    let mut entries: Vec<(String, Rgb)> = fig
        .series
        .iter()
        .zip(&colors)
        .map(|(s, &c)| (s.name.clone(), c))
        .collect();
    if let Some(bars) = &fig.bars {
        for (gi, (name, _)) in bars.groups.iter().enumerate() {
            entries.push((name.clone(), PALETTE[gi % PALETTE.len()]));
        }
    }
    let lx = r + 12.0;
    for (i, (name, col)) in entries.iter().enumerate().filter(|(_, e)| !e.0.is_empty()) {
        let y = t + 12.0 + 18.0 * i as f64;
        c.rect(lx, y - 8.0, 14.0, 8.0, *col);
        c.text(lx + 19.0, y, name, font(11.0, Anchor::Start, false));
    }
}

fn legend_width(fig: &Figure) -> f64 {
    let mut names: Vec<&str> = fig.series.iter().map(|s| s.name.as_str()).collect();
    if let Some(b) = &fig.bars {
        names.extend(b.groups.iter().map(|g| g.0.as_str()));
    }
    let longest = names.iter().map(|n| n.chars().count()).max().unwrap_or(0);
    if longest == 0 {
        0.0
    } else {
        30.0 + 6.5 * longest as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice_and_cover() {
        let t = ticks(0.0, 1180.0, 8);
        assert_eq!(t[0], 0.0);
        assert!(t.windows(2).all(|w| (w[1] - w[0] - 200.0).abs() < 1e-9), "{t:?}");
        let t = ticks(-0.013, 0.021, 6);
        assert!(t.contains(&0.0), "{t:?}");
        assert_eq!(fmt_tick(0.25), "0.25");
        assert_eq!(fmt_tick(1500.0), "1500");
    }

    #[test]
    fn colormap_ends() {
        assert_eq!(colormap(0.0), Rgb(68, 1, 84));
        assert_eq!(colormap(1.0), Rgb(253, 231, 37));
        assert_eq!(colormap(f64::NAN), Rgb(68, 1, 84));
    }
}
