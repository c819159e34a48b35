//! Small PNG charts for `wgrl aggregate`, drawn on a raster with a built-in 5x7 pixel font, so
//! that plots need neither Python nor a font on the machine: line charts with confidence bands
//! (learning curves) and point estimates with intervals (aggregates).

use wgrl_engine::render::Image;

/// A series of a line chart: (x, y, band low, band high) points in x order.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// A row of an interval chart: a point estimate and its interval.
pub struct Interval {
    pub name: String,
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
}

/// Distinct, colour-blind-friendly line colours (Okabe and Ito).
const PALETTE: [[u8; 3]; 8] = [
    [0, 114, 178],
    [230, 159, 0],
    [0, 158, 115],
    [204, 121, 167],
    [86, 180, 233],
    [213, 94, 0],
    [240, 228, 66],
    [0, 0, 0],
];
const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];
/// Glyph cells: 5x7 pixels drawn at `SCALE`, one blank column between glyphs.
const SCALE: i64 = 2;
const CHAR_W: i64 = 6 * SCALE;
const CHAR_H: i64 = 7 * SCALE;

pub struct Canvas {
    pub width: i64,
    pub height: i64,
    rgb: Vec<[u8; 3]>,
}

impl Canvas {
    pub fn new(width: i64, height: i64) -> Self {
        Self { width, height, rgb: vec![[255, 255, 255]; (width * height) as usize] }
    }

    pub fn pixel(&self, x: i64, y: i64) -> [u8; 3] {
        self.rgb[(y * self.width + x) as usize]
    }

    /// Blends `color` over the pixel with opacity `alpha`.
    fn put(&mut self, x: i64, y: i64, color: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x >= self.width || y >= self.height {
            return;
        }
        let p = &mut self.rgb[(y * self.width + x) as usize];
        for c in 0..3 {
            p[c] = (p[c] as f64 * (1.0 - alpha) + color[c] as f64 * alpha).round() as u8;
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, color: [u8; 3], alpha: f64) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.put(x, y, color, alpha);
            }
        }
    }

    /// A line `width` pixels thick (a square brush along the segment).
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), color: [u8; 3], width: i64) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let (x, y) = ((x0 + (x1 - x0) * t).round() as i64, (y0 + (y1 - y0) * t).round() as i64);
            self.rect(x - width / 2, y - width / 2, x + (width - 1) / 2, y + (width - 1) / 2, color, 1.0);
        }
    }

    /// Fills the area between two polylines over the same x pixels (a confidence band).
    fn band(&mut self, lo: &[(f64, f64)], hi: &[(f64, f64)], color: [u8; 3]) {
        for (seg_lo, seg_hi) in lo.windows(2).zip(hi.windows(2)) {
            let (xa, xb) = (seg_lo[0].0.round() as i64, seg_lo[1].0.round() as i64);
            for x in xa..=xb {
                let t = if xb == xa { 0.0 } else { (x - xa) as f64 / (xb - xa) as f64 };
                let y_lo = seg_lo[0].1 + (seg_lo[1].1 - seg_lo[0].1) * t;
                let y_hi = seg_hi[0].1 + (seg_hi[1].1 - seg_hi[0].1) * t;
                for y in y_hi.min(y_lo).round() as i64..=y_hi.max(y_lo).round() as i64 {
                    self.put(x, y, color, 0.2);
                }
            }
        }
    }

    /// Text with its top-left corner at (x, y); letters are drawn as capitals.
    pub fn text(&mut self, x: i64, y: i64, text: &str, color: [u8; 3]) {
        for (i, ch) in text.chars().enumerate() {
            let rows = glyph(ch.to_ascii_uppercase());
            for (r, bits) in rows.iter().enumerate() {
                for c in 0..5 {
                    if bits & (0x10 >> c) != 0 {
                        let (px, py) = (x + i as i64 * CHAR_W + c * SCALE, y + r as i64 * SCALE);
                        self.rect(px, py, px + SCALE - 1, py + SCALE - 1, color, 1.0);
                    }
                }
            }
        }
    }

    pub fn into_image(self) -> Image {
        let rgba = self.rgb.iter().flat_map(|p| [p[0], p[1], p[2], 255]).collect();
        Image { width: self.width as u32, height: self.height as u32, rgba }
    }

    /// The chart as a PNG file at `path`, written atomically.
    pub fn write_png(self, path: &std::path::Path) -> anyhow::Result<()> {
        use anyhow::Context;
        let png = wgrl_data::render::png_bytes(&self.into_image()).context("encoding a plot")?;
        Ok(crate::write_atomic(path, &png)?)
    }
}

fn text_width(text: &str) -> i64 {
    text.chars().count() as i64 * CHAR_W
}

/// "Nice" tick values covering [lo, hi]: about `n` of them, steps of 1, 2 or 5 times a power of 10.
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| span / s <= n as f64).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn label(v: f64) -> String {
    if v.abs() >= 10_000.0 {
        format!("{}K", (v / 1000.0).round())
    } else if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// Plot area of a chart: left, top, right, bottom pixels.
struct Frame {
    left: i64,
    top: i64,
    right: i64,
    bottom: i64,
}

/// A line chart of `series` (mean lines with bands), x and y ranges from the data, y covering
/// `y_span` at least (normalized scores: 0 to 100), a legend below.
/// A series without points keeps its colour and draws nothing, so that charts of the same
/// series colour each alike.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, y_span: (f64, f64), series: &[Series]) -> Canvas {
    let legend_rows = series.iter().filter(|s| !s.points.is_empty()).count().div_ceil(2) as i64;
    // The legend starts below the x axis's label.
    let legend_top = 428;
    let (w, h) = (720, legend_top + 10 + legend_rows * (CHAR_H + 6));
    let mut c = Canvas::new(w, h);
    // The title on top, the y axis's label below it.
    let f = Frame { left: 70, top: 56, right: w - 20, bottom: 380 };
    let pts = || series.iter().flat_map(|s| s.points.iter());
    let (x_lo, x_hi) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y_lo, mut y_hi) = pts().fold(y_span, |(a, b), p| (a.min(p.2), b.max(p.3)));
    if !(x_lo.is_finite() && x_hi.is_finite()) {
        c.text(f.left, f.top, "NO DATA", INK);
        return c;
    }
    let (x_lo, x_hi) = if x_hi > x_lo { (x_lo, x_hi) } else { (x_lo - 1.0, x_hi + 1.0) };
    let pad = 0.05 * (y_hi - y_lo);
    (y_lo, y_hi) = (y_lo - pad, y_hi + pad);
    let sx = |x: f64| f.left as f64 + (x - x_lo) / (x_hi - x_lo) * (f.right - f.left) as f64;
    let sy = |y: f64| f.bottom as f64 - (y - y_lo) / (y_hi - y_lo) * (f.bottom - f.top) as f64;
    for t in ticks(y_lo, y_hi, 6) {
        let y = sy(t).round() as i64;
        c.rect(f.left, y, f.right, y, GRID, 1.0);
        let l = label(t);
        c.text(f.left - 6 - text_width(&l), y - CHAR_H / 2, &l, INK);
    }
    for t in ticks(x_lo, x_hi, 6) {
        let x = sx(t).round() as i64;
        c.rect(x, f.top, x, f.bottom, GRID, 1.0);
        let l = label(t);
        c.text(x - text_width(&l) / 2, f.bottom + 6, &l, INK);
    }
    c.rect(f.left, f.bottom, f.right, f.bottom, INK, 1.0);
    c.rect(f.left, f.top, f.left, f.bottom, INK, 1.0);
    let mut drawn = 0;
    for (i, s) in series.iter().enumerate() {
        if s.points.is_empty() {
            continue;
        }
        let color = PALETTE[i % PALETTE.len()];
        let line: Vec<(f64, f64)> = s.points.iter().map(|p| (sx(p.0), sy(p.1))).collect();
        let lo: Vec<(f64, f64)> = s.points.iter().map(|p| (sx(p.0), sy(p.2))).collect();
        let hi: Vec<(f64, f64)> = s.points.iter().map(|p| (sx(p.0), sy(p.3))).collect();
        c.band(&lo, &hi, color);
        for seg in line.windows(2) {
            c.line(seg[0], seg[1], color, 3);
        }
        for &(x, y) in &line {
            c.rect(x as i64 - 3, y as i64 - 3, x as i64 + 3, y as i64 + 3, color, 1.0);
        }
        let (lx, ly) = (f.left + (drawn % 2) * 330, legend_top + (drawn / 2) * (CHAR_H + 6));
        c.rect(lx, ly + 2, lx + 20, ly + CHAR_H - 3, color, 1.0);
        c.text(lx + 28, ly, &s.name, INK);
        drawn += 1;
    }
    c.text((w - text_width(title)) / 2, 10, title, INK);
    c.text(f.right - text_width(x_label), f.bottom + 6 + CHAR_H + 4, x_label, INK);
    c.text(4, f.top - CHAR_H - 6, y_label, INK);
    c
}

/// Point estimates with their intervals, one row each, on a shared horizontal axis.
pub fn interval_chart(title: &str, x_label: &str, rows: &[Interval]) -> Canvas {
    let name_w = rows.iter().map(|r| text_width(&r.name)).max().unwrap_or(0) + 16;
    let row_h = 34;
    let (w, h) = (name_w + 520, 70 + rows.len() as i64 * row_h + 40);
    let mut c = Canvas::new(w, h);
    let f = Frame { left: name_w, top: 40, right: w - 20, bottom: 40 + rows.len() as i64 * row_h };
    let (mut lo, mut hi) = rows.iter().fold((0.0f64, 100.0f64), |(a, b), r| (a.min(r.lo), b.max(r.hi)));
    let pad = 0.03 * (hi - lo);
    (lo, hi) = (lo - pad, hi + pad);
    let sx = |x: f64| f.left as f64 + (x - lo) / (hi - lo) * (f.right - f.left) as f64;
    for t in ticks(lo, hi, 6) {
        let x = sx(t).round() as i64;
        c.rect(x, f.top, x, f.bottom, GRID, 1.0);
        let l = label(t);
        c.text(x - text_width(&l) / 2, f.bottom + 6, &l, INK);
    }
    for (i, r) in rows.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let y = f.top + i as i64 * row_h + row_h / 2;
        c.text(8, y - CHAR_H / 2, &r.name, INK);
        c.rect(sx(r.lo).round() as i64, y - 7, sx(r.hi).round() as i64, y + 7, color, 0.35);
        let x = sx(r.value).round() as i64;
        c.rect(x - 2, y - 11, x + 2, y + 11, color, 1.0);
    }
    c.rect(f.left, f.bottom, f.right, f.bottom, INK, 1.0);
    c.text((w - text_width(title)) / 2, 10, title, INK);
    c.text(f.right - text_width(x_label), f.bottom + 6 + CHAR_H + 4, x_label, INK);
    c
}

/// 5x7 glyphs, a row per byte (bit 4 the leftmost pixel); a box for characters it lacks.
fn glyph(ch: char) -> [u8; 7] {
    match ch {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '[' => [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E],
        ']' => [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}
