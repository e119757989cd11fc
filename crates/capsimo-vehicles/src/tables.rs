//! Component data: CSV parsing (bundled ADVISOR data or user files in the same
//! column format) into regular-grid tables that the hot loop interpolates
//! without allocating or searching.
//!
//! Every table here is resampled once, at model construction, onto a uniform
//! grid, so an evaluation is two multiplications, a floor and a blend.

use crate::Error;

/// `max(a, b)` for a `b` that is not NaN: one `maxsd` (the std version adds NaN fix-ups
/// that the hot loop does not need); a NaN `a` gives `b`, as `f64::max` does.
#[inline(always)]
pub(crate) fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// `min(a, b)` for a `b` that is not NaN (see [`fmax`]).
#[inline(always)]
pub(crate) fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// `x.clamp(lo, hi)` for `lo ≤ hi`, without the std assertion; a NaN `x` stays NaN, as with
/// `f64::clamp`.
#[inline(always)]
pub(crate) fn fclamp(x: f64, lo: f64, hi: f64) -> f64 {
    let y = if x < lo { lo } else { x };
    if y > hi {
        hi
    } else {
        y
    }
}

/// Cell index of a clamped grid coordinate `s` ∈ [0, `last`] (NaN gives 0). Through `u32`:
/// a saturating float-to-u32 cast is a few instructions, a float-to-u64 one several more.
#[inline(always)]
fn cell_index(s: f64) -> usize {
    s as u32 as usize
}

/// Linear interpolation on a uniform 1-D grid; clamps outside the range.
/// Each cell stores its left value and its increment, so an evaluation reads one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Uniform1 {
    x0: f64,
    inv_dx: f64,
    last: f64,
    /// `last + 1`: the upper clamp of the grid coordinate.
    end: f64,
    cells: Vec<[f64; 2]>,
}

impl Uniform1 {
    /// Resample the piecewise-linear function through (`xs`, `ys`) (strictly
    /// increasing `xs`) onto `n` ≥ 2 uniform points from `xs[0]` to the last x.
    pub fn resample(xs: &[f64], ys: &[f64], n: usize) -> Self {
        let n = n.max(2);
        let x0 = xs[0];
        let x1 = xs[xs.len() - 1];
        let dx = (x1 - x0) / (n - 1) as f64;
        let y: Vec<f64> = (0..n).map(|k| pwl(xs, ys, x0 + dx * k as f64)).collect();
        let cells = y.windows(2).map(|w| [w[0], w[1] - w[0]]).collect();
        Uniform1 {
            x0,
            inv_dx: 1.0 / dx,
            last: (n - 2) as f64,
            end: (n - 1) as f64,
            cells,
        }
    }

    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        self.at(self.locate(x))
    }

    /// Cell index and fraction of `x`, reusable by every table on the same grid.
    #[inline]
    pub fn locate(&self, x: f64) -> (usize, f64) {
        let s = fclamp((x - self.x0) * self.inv_dx, 0.0, self.end);
        let i = cell_index(fmin(s, self.last));
        (i, s - i as f64)
    }

    /// Whether `other` is on the same grid (so that a location of one is one of the other).
    pub fn same_grid(&self, other: &Uniform1) -> bool {
        self.x0 == other.x0 && self.inv_dx == other.inv_dx && self.cells.len() == other.cells.len()
    }

    /// Value at a location from [`Uniform1::locate`] of a table on the same grid.
    #[inline]
    pub fn at(&self, (i, f): (usize, f64)) -> f64 {
        match self.cells.get(i) {
            Some(c) => c[0] + f * c[1],
            None => f64::NAN,
        }
    }
}

/// Two 1-D tables on the grid of the first, interpolated together (one location, one cell
/// read): gearbox loss coefficients, machine torque limits.
#[derive(Debug, Clone, PartialEq)]
pub struct UniformPair {
    x0: f64,
    inv_dx: f64,
    last: f64,
    end: f64,
    cells: Vec<[f64; 4]>,
}

impl UniformPair {
    /// `a` and `b` together on `a`'s grid; `b` must share it (as [`Uniform1::at`] assumes):
    /// cells `b` lacks read NaN, as `b.at` would.
    pub fn zip(a: &Uniform1, b: &Uniform1) -> Self {
        let cells = a
            .cells
            .iter()
            .enumerate()
            .map(|(i, ca)| {
                let cb = b.cells.get(i).copied().unwrap_or([f64::NAN; 2]);
                [ca[0], ca[1], cb[0], cb[1]]
            })
            .collect();
        UniformPair {
            x0: a.x0,
            inv_dx: a.inv_dx,
            last: a.last,
            end: a.end,
            cells,
        }
    }

    /// A table that reads NaN everywhere (for a table that is missing).
    pub fn nan() -> Self {
        UniformPair {
            x0: 0.0,
            inv_dx: 1.0,
            last: 0.0,
            end: 1.0,
            cells: vec![[f64::NAN; 4]],
        }
    }

    /// Both values at `x` (clamped to the grid), bit for bit those of the two tables.
    #[inline]
    pub fn eval(&self, x: f64) -> (f64, f64) {
        let s = fclamp((x - self.x0) * self.inv_dx, 0.0, self.end);
        let i = cell_index(fmin(s, self.last));
        let f = s - i as f64;
        match self.cells.get(i) {
            Some(c) => (c[0] + f * c[1], c[2] + f * c[3]),
            None => (f64::NAN, f64::NAN),
        }
    }
}

/// Bilinear interpolation on a uniform 2-D grid; clamps outside the range.
/// Each cell stores its two left-edge values and their increments along y, so an
/// evaluation reads one cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Uniform2 {
    x0: f64,
    inv_dx: f64,
    /// Upper clamps of the grid coordinates (`n - 1`) and last cell indices (`n - 2`).
    x_end: f64,
    x_last: f64,
    y0: f64,
    inv_dy: f64,
    /// Cells per x step (`ny - 1`).
    stride: usize,
    y_end: f64,
    y_last: f64,
    /// Cell (i, j) at `i * (ny - 1) + j`: `[z(i,j), z(i,j+1) − z(i,j), z(i+1,j), z(i+1,j+1) − z(i+1,j)]`.
    cells: Vec<[f64; 4]>,
}

impl Uniform2 {
    /// `f(x, y)` sampled on `nx` × `ny` uniform points (each ≥ 2) spanning the given ranges.
    pub fn from_fn(x: (f64, f64, usize), y: (f64, f64, usize), f: impl Fn(f64, f64) -> f64) -> Self {
        let (nx, ny) = (x.2.max(2), y.2.max(2));
        let dx = (x.1 - x.0) / (nx - 1) as f64;
        let dy = (y.1 - y.0) / (ny - 1) as f64;
        let mut z = Vec::with_capacity(nx * ny);
        for i in 0..nx {
            for j in 0..ny {
                z.push(f(x.0 + dx * i as f64, y.0 + dy * j as f64));
            }
        }
        let mut cells = Vec::with_capacity((nx - 1) * (ny - 1));
        for i in 0..nx - 1 {
            for j in 0..ny - 1 {
                let (r0, r1) = (i * ny + j, (i + 1) * ny + j);
                cells.push([z[r0], z[r0 + 1] - z[r0], z[r1], z[r1 + 1] - z[r1]]);
            }
        }
        Uniform2 {
            x0: x.0,
            inv_dx: 1.0 / dx,
            x_end: (nx - 1) as f64,
            x_last: (nx - 2) as f64,
            y0: y.0,
            inv_dy: 1.0 / dy,
            stride: ny - 1,
            y_end: (ny - 1) as f64,
            y_last: (ny - 2) as f64,
            cells,
        }
    }

    #[inline]
    pub fn eval(&self, x: f64, y: f64) -> f64 {
        let sx = fclamp((x - self.x0) * self.inv_dx, 0.0, self.x_end);
        let sy = fclamp((y - self.y0) * self.inv_dy, 0.0, self.y_end);
        let i = cell_index(fmin(sx, self.x_last));
        let j = cell_index(fmin(sy, self.y_last));
        let fx = sx - i as f64;
        let fy = sy - j as f64;
        let k = i * self.stride + j;
        let Some(c) = self.cells.get(k) else {
            return f64::NAN;
        };
        let a = c[0] + fy * c[1];
        let b = c[2] + fy * c[3];
        a + fx * (b - a)
    }
}

/// Piecewise-linear interpolation through sorted knots, clamped at the ends
/// (construction time only: it searches).
pub fn pwl(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    if x <= xs[0] {
        return ys[0];
    }
    let n = xs.len();
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let k = xs.partition_point(|&v| v <= x).clamp(1, n - 1);
    let (xa, xb, ya, yb) = (xs[k - 1], xs[k], ys[k - 1], ys[k]);
    ya + (yb - ya) * (x - xa) / (xb - xa)
}

/// A parsed CSV: named numeric columns.
pub struct Csv {
    origin: String,
    headers: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Csv {
    /// Parse `text`; every cell of the columns later asked for must be numeric.
    /// Non-numeric cells become NaN and are reported when a column is read.
    pub fn parse(text: &str, origin: &str) -> Result<Self, Error> {
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let headers: Vec<String> = rdr
            .headers()
            .map_err(|e| Error::Data {
                file: origin.to_string(),
                line: 1,
                message: e.to_string(),
            })?
            .iter()
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for (k, rec) in rdr.records().enumerate() {
            let rec = rec.map_err(|e| Error::Data {
                file: origin.to_string(),
                line: k + 2,
                message: e.to_string(),
            })?;
            rows.push(rec.iter().map(|c| c.parse::<f64>().unwrap_or(f64::NAN)).collect());
        }
        if rows.is_empty() {
            return Err(Error::Data {
                file: origin.to_string(),
                line: 1,
                message: "no data rows".into(),
            });
        }
        Ok(Csv {
            origin: origin.to_string(),
            headers,
            rows,
        })
    }

    /// A numeric column by name; a missing column or non-numeric cell is an error naming it.
    pub fn col(&self, name: &str) -> Result<Vec<f64>, Error> {
        let j = self.headers.iter().position(|h| h == name).ok_or_else(|| Error::Data {
            file: self.origin.clone(),
            line: 1,
            message: format!("missing column '{name}' (have: {})", self.headers.join(", ")),
        })?;
        let mut out = Vec::with_capacity(self.rows.len());
        for (k, r) in self.rows.iter().enumerate() {
            let v = r.get(j).copied().unwrap_or(f64::NAN);
            if !v.is_finite() {
                return Err(Error::Data {
                    file: self.origin.clone(),
                    line: k + 2,
                    message: format!("column '{name}' is not a finite number"),
                });
            }
            out.push(v);
        }
        Ok(out)
    }

    pub(crate) fn err(&self, message: String) -> Error {
        Error::Data {
            file: self.origin.clone(),
            line: 0,
            message,
        }
    }
}

/// Sorted unique values of a column (grid axis).
fn axis(v: &[f64]) -> Vec<f64> {
    let mut a = v.to_vec();
    a.sort_by(|x, y| x.total_cmp(y));
    a.dedup_by(|x, y| (*x - *y).abs() < 1e-9);
    a
}

/// Axes and values (`z[ix * ny + iy]`) of a 2-D grid.
type Grid2 = (Vec<f64>, Vec<f64>, Vec<f64>);

/// Read a full tensor grid `value(x, y)` from long-format columns.
fn grid2(csv: &Csv, xc: &[f64], yc: &[f64], vc: &[f64]) -> Result<Grid2, Error> {
    let xa = axis(xc);
    let ya = axis(yc);
    let mut z = vec![f64::NAN; xa.len() * ya.len()];
    for k in 0..xc.len() {
        let i = xa.partition_point(|&a| a < xc[k] - 1e-9);
        let j = ya.partition_point(|&a| a < yc[k] - 1e-9);
        z[i * ya.len() + j] = vc[k];
    }
    if z.iter().any(|v| v.is_nan()) || xa.len() < 2 || ya.len() < 2 {
        return Err(csv.err(format!("not a full {}×{} grid ({} rows)", xa.len(), ya.len(), xc.len())));
    }
    Ok((xa, ya, z))
}

/// Engine data: fuel rate map over (speed, brake torque) and torque limits.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineTables {
    /// Fuel mass rate [kg/s] over (ω [rad/s], T [N·m]), T from 0 (extrapolated) to the map's top.
    pub fuel_kg_s: Uniform2,
    /// Wide-open-throttle torque [N·m] over ω.
    pub max_torque_nm: Uniform1,
    /// ADVISOR's closed-throttle torque correlation [N·m] (negative) over ω.
    pub advisor_closed_throttle_nm: Uniform1,
    pub speed_min_rad_s: f64,
    pub speed_max_rad_s: f64,
    /// Peak brake torque over the speed range [N·m].
    pub peak_torque_nm: f64,
}

impl EngineTables {
    /// Parse the fuel map (`speed_rad_per_s, torque_Nm, fuel_rate_g_per_s`) and the limits
    /// (`speed_rad_per_s, max_torque_Nm, closed_throttle_torque_Nm_ADVISOR_JDMA_correlation`).
    /// `torque_scale` scales torque (and fuel rate, i.e. a larger engine of equal efficiency).
    pub fn parse(map: &Csv, lim: &Csv, torque_scale: f64) -> Result<Self, Error> {
        let (ws, ts, fs) = grid2(
            map,
            &map.col("speed_rad_per_s")?,
            &map.col("torque_Nm")?,
            &map.col("fuel_rate_g_per_s")?,
        )?;
        let nt = ts.len();
        // Extend the torque axis down to 0 N·m (the source starts at one step), extrapolating
        // the fuel rate linearly from the first two rows: the zero-load (idle) fuel rate.
        let dt = ts[1] - ts[0];
        if (ts[0] - dt).abs() > 1e-6 * dt.abs() {
            return Err(map.err(format!(
                "torque axis must be uniform starting at one step above 0 N·m (got {} then {})",
                ts[0], ts[1]
            )));
        }
        for w in ts.windows(2) {
            if ((w[1] - w[0]) - dt).abs() > 1e-6 * dt {
                return Err(map.err("torque axis is not uniform".into()));
            }
        }
        let dw = ws[1] - ws[0];
        for w in ws.windows(2) {
            if ((w[1] - w[0]) - dw).abs() > 1e-3 * dw {
                return Err(map.err("speed axis is not uniform".into()));
            }
        }
        let mut tax = vec![0.0];
        tax.extend_from_slice(&ts);
        let nw = ws.len();
        let mut z = vec![0.0; nw * (nt + 1)];
        for i in 0..nw {
            let f1 = fs[i * nt];
            let f2 = fs[i * nt + 1];
            z[i * (nt + 1)] = (2.0 * f1 - f2).max(0.25 * f1);
            for j in 0..nt {
                z[i * (nt + 1) + j + 1] = fs[i * nt + j];
            }
        }
        let fuel = Uniform2::from_fn(
            (ws[0], ws[nw - 1], nw),
            (0.0, tax[nt] * torque_scale, nt + 1),
            |w, t| {
                let i = (((w - ws[0]) / dw).round() as usize).min(nw - 1);
                let j = ((t / torque_scale / dt).round() as usize).min(nt);
                z[i * (nt + 1) + j] * 1e-3 * torque_scale
            },
        );
        let lw = lim.col("speed_rad_per_s")?;
        let lt: Vec<f64> = lim.col("max_torque_Nm")?.iter().map(|t| t * torque_scale).collect();
        let lc: Vec<f64> = lim
            .col("closed_throttle_torque_Nm_ADVISOR_JDMA_correlation")?
            .iter()
            .map(|t| t * torque_scale)
            .collect();
        if lw.windows(2).any(|w| w[1] <= w[0]) {
            return Err(lim.err("speed_rad_per_s must be strictly increasing".into()));
        }
        let peak = lt.iter().cloned().fold(0.0, f64::max);
        Ok(EngineTables {
            fuel_kg_s: fuel,
            max_torque_nm: Uniform1::resample(&lw, &lt, 111),
            advisor_closed_throttle_nm: Uniform1::resample(&lw, &lc, 111),
            speed_min_rad_s: lw[0],
            speed_max_rad_s: lw[lw.len() - 1],
            peak_torque_nm: peak,
        })
    }

    /// The map resized on the Willans line: an engine of `fuel_scale` times the map engine's
    /// displacement at equal mean effective pressures, so fuel(ω, T) = s·fuel_map(ω, T/s)
    /// (friction and zero-load fuel scale with displacement, as displacement × FMEP), with its
    /// full-load curve scaled to the peak power `peak_power_w` [W] (the map's shape). Where the
    /// full load reaches beyond the map's top torque the fuel rate is extended along the
    /// Willans line (linearly in torque from the top two rows). The ADVISOR closed-throttle
    /// column scales with displacement.
    pub fn parse_sized(map: &Csv, lim: &Csv, fuel_scale: f64, peak_power_w: f64) -> Result<Self, Error> {
        let reference = Self::parse(map, lim, 1.0)?;
        let lw = lim.col("speed_rad_per_s")?;
        let lt_ref = lim.col("max_torque_Nm")?;
        let p_ref = lw.iter().zip(&lt_ref).map(|(w, t)| w * t).fold(0.0, f64::max);
        if !(p_ref > 0.0 && peak_power_w > 0.0) {
            return Err(lim.err("the full-load curve has no positive power to scale".into()));
        }
        let s_wot = peak_power_w / p_ref;
        let lt: Vec<f64> = lt_ref.iter().map(|t| t * s_wot).collect();
        let lc: Vec<f64> = lim
            .col("closed_throttle_torque_Nm_ADVISOR_JDMA_correlation")?
            .iter()
            .map(|t| t * fuel_scale)
            .collect();
        let peak = lt.iter().cloned().fold(0.0, f64::max);
        // the map's grid, with its 0 N·m row, sampled where the reference table has its points
        let (ws, ts, fs) = grid2(
            map,
            &map.col("speed_rad_per_s")?,
            &map.col("torque_Nm")?,
            &map.col("fuel_rate_g_per_s")?,
        )?;
        let (nw, nt) = (ws.len(), ts.len());
        let dt = ts[1] - ts[0];
        let zero_row = |i: usize| (2.0 * fs[i * nt] - fs[i * nt + 1]).max(0.25 * fs[i * nt]);
        let at = |i: usize, j: usize| -> f64 {
            // fuel [g/s] of the map at speed row i and torque row j (0 = the 0 N·m row),
            // beyond the top row along the line through the top two
            if j == 0 {
                zero_row(i)
            } else if j <= nt {
                fs[i * nt + j - 1]
            } else {
                let (a, b) = (fs[i * nt + nt - 2], fs[i * nt + nt - 1]);
                b + (j - nt) as f64 * (b - a)
            }
        };
        let top = (ts[nt - 1] * fuel_scale).max(peak * 1.05);
        let n_t = ((top / (dt * fuel_scale)).ceil() as usize).max(nt) + 1;
        let t_top = (n_t - 1) as f64 * dt * fuel_scale;
        let dw = ws[1] - ws[0];
        let fuel = Uniform2::from_fn((ws[0], ws[nw - 1], nw), (0.0, t_top, n_t), |w, t| {
            let i = (((w - ws[0]) / dw).round() as usize).min(nw - 1);
            let j = ((t / fuel_scale / dt).round() as usize).min(n_t - 1);
            at(i, j) * 1e-3 * fuel_scale
        });
        Ok(EngineTables {
            fuel_kg_s: fuel,
            max_torque_nm: Uniform1::resample(&lw, &lt, 111),
            advisor_closed_throttle_nm: Uniform1::resample(&lw, &lc, 111),
            speed_min_rad_s: reference.speed_min_rad_s,
            speed_max_rad_s: reference.speed_max_rad_s,
            peak_torque_nm: peak,
        })
    }
}

/// Electric machine (incl. inverter): loss power map and torque limits.
#[derive(Debug, Clone, PartialEq)]
pub struct MachineTables {
    /// Loss power [W] (≥ 0) over (|ω| [rad/s], T [N·m]); electrical power = T·ω + loss.
    pub loss_w: Uniform2,
    /// Motoring torque limit [N·m] (≥ 0) over |ω|.
    pub max_torque_nm: Uniform1,
    /// Generating torque limit [N·m] (≤ 0) over |ω|.
    pub min_torque_nm: Uniform1,
    pub speed_max_rad_s: f64,
}

impl MachineTables {
    /// Parse the efficiency map (`speed_rad_per_s, torque_Nm, efficiency_pct_motor_plus_inverter`)
    /// and limits (`speed_rad_per_s, max_motoring_torque_Nm, max_generating_torque_Nm`).
    /// `torque_scale` scales torque and losses (a longer machine of equal efficiency).
    pub fn parse(map: &Csv, lim: &Csv, torque_scale: f64) -> Result<Self, Error> {
        let (ws, ts, es) = grid2(
            map,
            &map.col("speed_rad_per_s")?,
            &map.col("torque_Nm")?,
            &map.col("efficiency_pct_motor_plus_inverter")?,
        )?;
        let (nw, nt) = (ws.len(), ts.len());
        if es.iter().any(|e| !(0.0..=100.0).contains(e)) {
            return Err(map.err("efficiency outside 0..100 %".into()));
        }
        // Loss power at each source grid point. Efficiency is meaningless where T·ω = 0: the
        // 0 rpm row takes the losses of the first non-zero speed (copper losses dominate there,
        // and the source copies that row anyway), and the columns at and next to 0 N·m (source
        // placeholders) are interpolated from the nearest genuine columns on either side.
        let mut loss = vec![0.0; nw * nt];
        for i in 0..nw {
            for j in 0..nt {
                let p = (ws[i] * ts[j]).abs();
                let eta = (es[i * nt + j] / 100.0).clamp(0.05, 1.0);
                loss[i * nt + j] = if ts[j] > 0.0 {
                    p * (1.0 / eta - 1.0)
                } else {
                    p * (1.0 - eta)
                };
            }
        }
        let first_w = ws.iter().position(|&w| w > 0.0).unwrap_or(0);
        for i in 0..first_w {
            for j in 0..nt {
                loss[i * nt + j] = loss[first_w * nt + j];
            }
        }
        let jp = ts.iter().position(|&t| t > 1e-9);
        let jz = ts.iter().position(|&t| t.abs() < 1e-9);
        if let (Some(jp), Some(jz)) = (jp, jz) {
            // genuine negative column: two steps below zero if present
            let jn = jz.saturating_sub(2);
            if jn < jz {
                for i in 0..nw {
                    let (ta, la) = (ts[jn], loss[i * nt + jn]);
                    let (tb, lb) = (ts[jp], loss[i * nt + jp]);
                    for j in (jn + 1)..jp {
                        loss[i * nt + j] = la + (lb - la) * (ts[j] - ta) / (tb - ta);
                    }
                }
            }
        }
        let dt_min = ts.windows(2).map(|w| w[1] - w[0]).fold(f64::INFINITY, f64::min);
        let n_t = (((ts[nt - 1] - ts[0]) / dt_min).round() as usize + 1).max(2);
        let dw_min = ws.windows(2).map(|w| w[1] - w[0]).fold(f64::INFINITY, f64::min);
        let n_w = (((ws[nw - 1] - ws[0]) / dw_min).round() as usize + 1).max(2);
        let s = torque_scale;
        let lossmap = Uniform2::from_fn((ws[0], ws[nw - 1], n_w), (ts[0] * s, ts[nt - 1] * s, n_t), |w, t| {
            // bilinear on the (possibly non-uniform) source grid
            let tt = t / s;
            let row: Vec<f64> = (0..nw).map(|i| pwl(&ts, &loss[i * nt..(i + 1) * nt], tt)).collect();
            pwl(&ws, &row, w) * s
        });
        let lw = lim.col("speed_rad_per_s")?;
        let tmax: Vec<f64> = lim.col("max_motoring_torque_Nm")?.iter().map(|t| t * s).collect();
        let tmin: Vec<f64> = lim.col("max_generating_torque_Nm")?.iter().map(|t| t * s).collect();
        if tmax.iter().any(|t| *t < 0.0) || tmin.iter().any(|t| *t > 0.0) {
            return Err(lim.err("motoring limits must be ≥ 0 and generating limits ≤ 0".into()));
        }
        if lw.windows(2).any(|w| w[1] <= w[0]) {
            return Err(lim.err("speed_rad_per_s must be strictly increasing".into()));
        }
        Ok(MachineTables {
            loss_w: lossmap,
            max_torque_nm: Uniform1::resample(&lw, &tmax, 181),
            min_torque_nm: Uniform1::resample(&lw, &tmin, 181),
            speed_max_rad_s: lw[lw.len() - 1],
        })
    }
}

/// Battery cell at one temperature: OCV and resistances by soc.
#[derive(Debug, Clone, PartialEq)]
pub struct CellTables {
    pub ocv_v: Uniform1,
    pub r_dis_ohm: Uniform1,
    pub r_chg_ohm: Uniform1,
    pub capacity_ah: f64,
    pub coulombic_eff: f64,
}

impl CellTables {
    /// Parse the rows of `temperature_c` from (`temperature_C, soc_frac, ocv_V_per_cell,
    /// r_discharge_mOhm_per_cell, r_charge_mOhm_per_cell, capacity_Ah_C3_at_temp, coulombic_eff_frac`).
    pub fn parse(csv: &Csv, temperature_c: f64) -> Result<Self, Error> {
        let temp = csv.col("temperature_C")?;
        let soc = csv.col("soc_frac")?;
        let ocv = csv.col("ocv_V_per_cell")?;
        let rd = csv.col("r_discharge_mOhm_per_cell")?;
        let rc = csv.col("r_charge_mOhm_per_cell")?;
        let cap = csv.col("capacity_Ah_C3_at_temp")?;
        let ce = csv.col("coulombic_eff_frac")?;
        let rows: Vec<usize> = (0..temp.len())
            .filter(|&k| (temp[k] - temperature_c).abs() < 1e-6)
            .collect();
        if rows.len() < 2 {
            return Err(csv.err(format!("fewer than two rows at temperature_C = {temperature_c}")));
        }
        let xs: Vec<f64> = rows.iter().map(|&k| soc[k]).collect();
        if xs.windows(2).any(|w| w[1] <= w[0]) || xs[0] > 0.0 || xs[xs.len() - 1] < 1.0 {
            return Err(csv.err("soc_frac must increase strictly from 0 to 1".into()));
        }
        let pick = |v: &[f64], scale: f64| -> Vec<f64> { rows.iter().map(|&k| v[k] * scale).collect() };
        let r_d = pick(&rd, 1e-3);
        let r_c = pick(&rc, 1e-3);
        if r_d.iter().chain(r_c.iter()).any(|r| *r <= 0.0) {
            return Err(csv.err("resistances must be > 0".into()));
        }
        let capacity_ah = cap[rows[0]];
        let coulombic_eff = ce[rows[0]];
        if capacity_ah <= 0.0 || !(0.5..=1.0).contains(&coulombic_eff) {
            return Err(csv.err("capacity must be > 0 and coulombic efficiency in 0.5..1".into()));
        }
        Ok(CellTables {
            ocv_v: Uniform1::resample(&xs, &pick(&ocv, 1.0), 41),
            r_dis_ohm: Uniform1::resample(&xs, &r_d, 41),
            r_chg_ohm: Uniform1::resample(&xs, &r_c, 41),
            capacity_ah,
            coulombic_eff,
        })
    }
}

/// Gearbox + final drive losses, fitted from an efficiency map over (gear, output speed,
/// output torque) as a loss torque at the output `L = c0(γ, ω) + c1(γ, ω)·|T_out|`.
///
/// The ADVISOR map is generated exactly by such a model (a spin loss plus a load-proportional
/// loss, equal in both power directions), so the least-squares fit at each (gear, speed)
/// reproduces it to a fraction of a per cent while staying smooth through zero torque.
#[derive(Debug, Clone, PartialEq)]
pub struct GearboxTables {
    /// Per gear (index 0 = 1st): c0 [N·m] over output speed [rad/s].
    pub c0_nm: Vec<Uniform1>,
    /// Per gear: c1 [1] over output speed.
    pub c1: Vec<Uniform1>,
}

impl GearboxTables {
    /// Parse `gear, output_speed_rad_per_s, output_torque_Nm, efficiency_frac`; `n_gears` must match.
    pub fn parse(csv: &Csv, n_gears: usize) -> Result<Self, Error> {
        let g = csv.col("gear")?;
        let w = csv.col("output_speed_rad_per_s")?;
        let t = csv.col("output_torque_Nm")?;
        let e = csv.col("efficiency_frac")?;
        let mut c0s = Vec::new();
        let mut c1s = Vec::new();
        for gear in 1..=n_gears {
            let idx: Vec<usize> = (0..g.len()).filter(|&k| (g[k] - gear as f64).abs() < 1e-9).collect();
            if idx.is_empty() {
                return Err(csv.err(format!("no rows for gear {gear}")));
            }
            let speeds = axis(&idx.iter().map(|&k| w[k]).collect::<Vec<_>>());
            let mut sp = Vec::new();
            let mut a0 = Vec::new();
            let mut a1 = Vec::new();
            for &s in &speeds {
                if s <= 0.0 {
                    continue;
                }
                // least squares L = c0 + c1·T over positive torques with usable efficiency
                let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for &k in &idx {
                    if (w[k] - s).abs() < 1e-9 && t[k] > 0.0 && e[k] > 0.05 && e[k] < 1.0 {
                        let l = t[k] * (1.0 / e[k] - 1.0);
                        n += 1.0;
                        sx += t[k];
                        sy += l;
                        sxx += t[k] * t[k];
                        sxy += t[k] * l;
                    }
                }
                if n < 2.0 {
                    continue;
                }
                let den = n * sxx - sx * sx;
                let c1 = ((n * sxy - sx * sy) / den).max(0.0);
                let c0 = ((sy - c1 * sx) / n).max(0.0);
                sp.push(s);
                a0.push(c0);
                a1.push(c1);
            }
            if sp.len() < 2 {
                return Err(csv.err(format!("gear {gear}: too few usable speed points")));
            }
            // 0 rad/s takes the lowest genuine speed's coefficients.
            sp.insert(0, 0.0);
            a0.insert(0, a0[0]);
            a1.insert(0, a1[0]);
            let n = (sp[sp.len() - 1] / 1.0).round() as usize + 1;
            c0s.push(Uniform1::resample(&sp, &a0, n.max(2)));
            c1s.push(Uniform1::resample(&sp, &a1, n.max(2)));
        }
        Ok(GearboxTables { c0_nm: c0s, c1: c1s })
    }
}

/// Gear ratios of one transmission from `transmission_id, gear, gear_ratio_in_over_out, final_drive_ratio`.
pub fn gear_ratios(text: &str, origin: &str, id: &str) -> Result<(Vec<f64>, f64), Error> {
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let h = rdr
        .headers()
        .map_err(|e| Error::Data {
            file: origin.into(),
            line: 1,
            message: e.to_string(),
        })?
        .clone();
    let col = |n: &str| {
        h.iter().position(|x| x == n).ok_or_else(|| Error::Data {
            file: origin.into(),
            line: 1,
            message: format!("missing column '{n}'"),
        })
    };
    let (ci, cr, cf) = (
        col("transmission_id")?,
        col("gear_ratio_in_over_out")?,
        col("final_drive_ratio")?,
    );
    let mut ratios = Vec::new();
    let mut fd = f64::NAN;
    for (k, rec) in rdr.records().enumerate() {
        let rec = rec.map_err(|e| Error::Data {
            file: origin.into(),
            line: k + 2,
            message: e.to_string(),
        })?;
        if rec.get(ci) == Some(id) {
            let r: f64 = rec.get(cr).and_then(|s| s.parse().ok()).unwrap_or(f64::NAN);
            fd = rec.get(cf).and_then(|s| s.parse().ok()).unwrap_or(f64::NAN);
            ratios.push(r);
        }
    }
    if ratios.is_empty() || ratios.iter().any(|r| !r.is_finite()) || !fd.is_finite() {
        return Err(Error::Data {
            file: origin.into(),
            line: 0,
            message: format!("no valid rows for transmission '{id}'"),
        });
    }
    Ok((ratios, fd))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_interpolation_is_exact_for_linear_functions() {
        let u = Uniform1::resample(&[0.0, 1.0, 3.0], &[0.0, 2.0, 6.0], 7);
        assert!((u.eval(2.5) - 5.0).abs() < 1e-12);
        assert_eq!(u.eval(-1.0), 0.0);
        assert_eq!(u.eval(9.0), 6.0);
        let m = Uniform2::from_fn((0.0, 2.0, 3), (0.0, 4.0, 5), |x, y| 2.0 * x + 3.0 * y + 1.0);
        assert!((m.eval(1.3, 2.7) - (2.6 + 8.1 + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn paired_tables_read_bit_for_bit_what_the_single_tables_read() {
        let a = Uniform1::resample(&[0.0, 2.0, 5.0, 9.0], &[1.0, -3.0, 4.5, 0.25], 37);
        let b = Uniform1::resample(&[0.0, 1.0, 9.0], &[0.0, 7.0, -2.0], 37);
        let p = UniformPair::zip(&a, &b);
        for k in -20..=200 {
            let x = k as f64 * 0.0517;
            let (pa, pb) = p.eval(x);
            assert_eq!(pa.to_bits(), a.eval(x).to_bits(), "x = {x}");
            assert_eq!(pb.to_bits(), b.at(a.locate(x)).to_bits(), "x = {x}");
        }
        // a second table on a coarser grid has no cells where the first has: NaN, as `at` gives
        let short = Uniform1::resample(&[0.0, 9.0], &[0.0, 1.0], 5);
        assert!(UniformPair::zip(&a, &short).eval(8.9).1.is_nan());
        assert!(a.same_grid(&b) && !a.same_grid(&short));
    }

    #[test]
    fn fast_min_max_clamp_agree_with_std_and_keep_nan() {
        for x in [-2.5, -1.0, -0.3, 0.0, 0.7, 1.0, 3.0] {
            assert_eq!(fclamp(x, -1.0, 1.0), x.clamp(-1.0, 1.0));
            assert_eq!(fmax(x, 0.5), x.max(0.5));
            assert_eq!(fmin(x, 0.5), x.min(0.5));
        }
        assert!(fclamp(f64::NAN, 0.0, 1.0).is_nan());
        assert_eq!(fmax(f64::NAN, 0.5), 0.5);
        assert_eq!(fmin(f64::NAN, 0.5), 0.5);
        // the u32 cell index floors like the former usize one, and NaN goes to cell 0
        assert_eq!(cell_index(3.999_999), 3);
        assert_eq!(cell_index(f64::NAN), 0);
    }
}
