//! Pictures of histograms a person can read. [`plot_histogram_2d`]: value along x, gradient
//! magnitude along y (growing upward), counts as colours (logarithmic by default) and a colour
//! bar; [`plot_histogram_1d`]: bars of counts (linear or logarithmic) over value. Both share one
//! axis drawing (frame, tick labels on both axes, axis titles, title). Returns RGB pixels; writing a PNG is the caller's business (this
//! crate does no I/O). Text uses a small 5×7 bitmap font defined here (digits, capitals and a
//! few signs; lowercase is drawn as capitals).

use crate::Histogram2d;
use voltile_core::Histogram;

/// An 8-bit RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width × height × 3` bytes.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    fn new(width: usize, height: usize, bg: [u8; 3]) -> Self {
        let mut pixels = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            pixels.extend_from_slice(&bg);
        }
        RgbImage {
            width: width as u32,
            height: height as u32,
            pixels,
        }
    }

    /// The pixel at (x, y).
    pub fn get(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.pixels[i..i + 3].copy_from_slice(&c);
    }

    fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }
}

/// How to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotOptions {
    /// Colour by `ln(1 + count)` (the seed's logarithmic histogram) rather than by count.
    pub log: bool,
    /// Title drawn above the plot (e.g. the dataset name).
    pub title: String,
    /// Target size of the plot area in pixels (each bin becomes a whole number of pixels).
    pub plot_px: usize,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            log: true,
            title: String::new(),
            plot_px: 512,
        }
    }
}

const BG: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [20, 20, 20];
const EMPTY: [u8; 3] = [0, 0, 0];

/// The colour map: dark blue-violet through red and orange to pale yellow, for `t` in [0, 1].
pub fn colormap(t: f64) -> [u8; 3] {
    const STOPS: [(f64, [f64; 3]); 6] = [
        (0.0, [30.0, 10.0, 80.0]),
        (0.25, [110.0, 20.0, 130.0]),
        (0.5, [200.0, 50.0, 90.0]),
        (0.7, [240.0, 110.0, 30.0]),
        (0.85, [250.0, 190.0, 40.0]),
        (1.0, [252.0, 252.0, 180.0]),
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    for w in STOPS.windows(2) {
        let ((t0, c0), (t1, c1)) = (w[0], w[1]);
        if t <= t1 {
            let f = (t - t0) / (t1 - t0);
            return [0, 1, 2].map(|k| (c0[k] + f * (c1[k] - c0[k])).round() as u8);
        }
    }
    STOPS[5].1.map(|v| v as u8)
}

/// The colour of one count given the largest count (black for zero).
pub fn count_colour(count: u64, max_count: u64, log: bool) -> [u8; 3] {
    if count == 0 || max_count == 0 {
        return EMPTY;
    }
    let t = if log {
        (count as f64).ln_1p() / (max_count as f64).ln_1p()
    } else {
        count as f64 / max_count as f64
    };
    colormap(t)
}

/// Renders `h` (see the module docs).
pub fn plot_histogram_2d(h: &Histogram2d, opts: &PlotOptions) -> RgbImage {
    let (nv, ng) = (h.value_bins.max(1), h.grad_bins.max(1));
    // Whole pixels per bin, or whole bins per pixel when there are more bins than pixels.
    let px = |bins: usize| -> (usize, usize) {
        if bins >= opts.plot_px.max(1) {
            (1, bins.div_ceil(opts.plot_px.max(1)))
        } else {
            ((opts.plot_px / bins).max(1), 1)
        }
    };
    let ((sxv, dvv), (sxg, dvg)) = (px(nv), px(ng));
    let pw = nv.div_ceil(dvv) * sxv;
    let ph = ng.div_ceil(dvg) * sxg;
    let (left, right, top, bottom) = (
        86usize,
        110usize,
        if opts.title.is_empty() { 16 } else { 40 },
        56usize,
    );
    let mut img = RgbImage::new(left + pw + right, top + ph + bottom, BG);
    let max = h.max_count();

    // Cells (y grows upward): the sum of the bins each pixel covers.
    for gy in 0..ng.div_ceil(dvg) {
        for vx in 0..nv.div_ceil(dvv) {
            let mut c = 0u64;
            for g in gy * dvg..((gy + 1) * dvg).min(ng) {
                for v in vx * dvv..((vx + 1) * dvv).min(nv) {
                    c += h.counts[g * nv + v];
                }
            }
            let col = count_colour(c, max * (dvv * dvg) as u64, opts.log);
            let x = left + vx * sxv;
            let y = top + ph - (gy + 1) * sxg;
            img.fill_rect(x as i64, y as i64, sxv as i64, sxg as i64, col);
        }
    }
    let frame = Frame {
        left: left as i64,
        top: top as i64,
        width: pw as i64,
        height: ph as i64,
    };
    let grad = |f: f64| h.grad_min + f * (h.grad_max - h.grad_min);
    draw_axes(
        &mut img,
        &frame,
        (h.value_min, h.value_max),
        &grad,
        "GRADIENT MAGNITUDE",
        &opts.title,
    );
    let (t, b) = (frame.top - 1, frame.top + frame.height);
    // Colour bar with its scale.
    let cb_x = (left + pw + 24) as i64;
    let cb_w = 16i64;
    for yy in 0..ph {
        let f = 1.0 - yy as f64 / (ph.max(2) - 1) as f64;
        img.fill_rect(cb_x, (top + yy) as i64, cb_w, 1, colormap(f));
    }
    img.fill_rect(cb_x - 1, t, cb_w + 2, 1, INK);
    img.fill_rect(cb_x - 1, b, cb_w + 2, 1, INK);
    img.fill_rect(cb_x - 1, t, 1, b - t + 1, INK);
    img.fill_rect(cb_x + cb_w, t, 1, b - t + 1, INK);
    draw_text(
        &mut img,
        cb_x + cb_w + 5,
        t,
        &format_number(max as f64),
        1,
        INK,
    );
    draw_text(&mut img, cb_x + cb_w + 5, b - 7, "1", 1, INK);
    let scale = if opts.log { "LOG" } else { "LINEAR" };
    draw_text(&mut img, cb_x - 4, b + 9, "COUNT", 1, INK);
    draw_text(&mut img, cb_x - 4, b + 19, scale, 1, INK);
    img
}

/// Where the plot area lies in the image.
#[derive(Debug, Clone, Copy)]
struct Frame {
    left: i64,
    top: i64,
    width: i64,
    height: i64,
}

/// The parts every plot shares: a frame around the plot area, five ticks with labels on each
/// axis (x: linear over `x_range`, titled VALUE; y: `y_at(fraction of the height)`), the axis
/// titles and the plot title centred above.
fn draw_axes(
    img: &mut RgbImage,
    f: &Frame,
    x_range: (f64, f64),
    y_at: &dyn Fn(f64) -> f64,
    y_title: &str,
    title: &str,
) {
    let (l, t, r, b) = (f.left - 1, f.top - 1, f.left + f.width, f.top + f.height);
    img.fill_rect(l, t, r - l + 1, 1, INK);
    img.fill_rect(l, b, r - l + 1, 1, INK);
    img.fill_rect(l, t, 1, b - t + 1, INK);
    img.fill_rect(r, t, 1, b - t + 1, INK);
    for k in 0..=4 {
        let q = k as f64 / 4.0;
        let x = f.left + (q * f.width as f64).round() as i64 - (k == 4) as i64;
        img.fill_rect(x, b + 1, 1, 5, INK);
        let label = format_number(x_range.0 + q * (x_range.1 - x_range.0));
        let w = text_width(&label, 1) as i64;
        draw_text(img, x - w / 2, b + 9, &label, 1, INK);
        let y = b - (q * f.height as f64).round() as i64 + (k == 4) as i64 - 1;
        img.fill_rect(l - 5, y, 5, 1, INK);
        let label = format_number(y_at(q));
        let w = text_width(&label, 1) as i64;
        draw_text(img, l - 8 - w, y - 3, &label, 1, INK);
    }
    let xt = "VALUE";
    draw_text(
        img,
        f.left + (f.width - text_width(xt, 2) as i64) / 2,
        b + 24,
        xt,
        2,
        INK,
    );
    let yw = text_width(y_title, 2) as i64;
    draw_text_up(img, 8, f.top + (f.height + yw) / 2, y_title, 2, INK);
    if !title.is_empty() {
        let w = text_width(title, 2) as i64;
        draw_text(img, f.left + (f.width - w) / 2, 12, title, 2, INK);
    }
}

const BAR: [u8; 3] = [60, 100, 170];

/// Renders a 1D histogram as bars: value along x (each bin a whole number of pixels, or several
/// bins summed per pixel when there are more bins than `plot_px`), count up the y axis, linear
/// or `ln(1 + count)` (`opts.log`, the y labels then give counts at the ticks), with the same
/// axes, labels and font as [`plot_histogram_2d`].
pub fn plot_histogram_1d(h: &Histogram, opts: &PlotOptions) -> RgbImage {
    let nb = h.counts.len().max(1);
    let target = opts.plot_px.max(1);
    let (sx, per) = if nb >= target {
        (1, nb.div_ceil(target))
    } else {
        ((target / nb).max(1), 1)
    };
    let cols = nb.div_ceil(per);
    let pw = cols * sx;
    let ph = (target / 2).max(64);
    let (left, right, top, bottom) = (
        86usize,
        24usize,
        if opts.title.is_empty() { 16 } else { 40 },
        56usize,
    );
    let mut img = RgbImage::new(left + pw + right, top + ph + bottom, BG);
    let sums: Vec<u64> = (0..cols)
        .map(|c| {
            h.counts[c * per..((c + 1) * per).min(h.counts.len())]
                .iter()
                .sum()
        })
        .collect();
    let max = sums.iter().copied().max().unwrap_or(0);
    let scale = |c: u64| -> f64 {
        if max == 0 {
            0.0
        } else if opts.log {
            (c as f64).ln_1p() / (max as f64).ln_1p()
        } else {
            c as f64 / max as f64
        }
    };
    for (c, &n) in sums.iter().enumerate() {
        // A non-zero bin is at least one pixel tall, so it is never invisible.
        let hpx = ((scale(n) * ph as f64).round() as usize).max((n > 0) as usize);
        let x = left + c * sx;
        img.fill_rect(
            x as i64,
            (top + ph - hpx) as i64,
            sx as i64,
            hpx as i64,
            BAR,
        );
    }
    let frame = Frame {
        left: left as i64,
        top: top as i64,
        width: pw as i64,
        height: ph as i64,
    };
    let m = max as f64;
    let count_at = |q: f64| {
        if opts.log {
            (q * m.ln_1p()).exp_m1().round()
        } else {
            q * m
        }
    };
    let y_title = if opts.log { "COUNT (LOG)" } else { "COUNT" };
    draw_axes(
        &mut img,
        &frame,
        (h.min, h.max),
        &count_at,
        y_title,
        &opts.title,
    );
    img
}

/// A short label: up to four significant digits, exponent form for very large or small values.
pub fn format_number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return if v.is_finite() {
            "0".into()
        } else {
            format!("{v}").to_uppercase()
        };
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = trim_zeros(m);
        return format!("{m}E{e}");
    }
    let digits = (4 - (a.log10().floor() as i32 + 1)).clamp(0, 6) as usize;
    trim_zeros(&format!("{v:.digits$}"))
}

fn trim_zeros(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

/// 5×7 glyphs, one byte per row, bit 4 = leftmost column.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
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
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '|' => [0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        '/' => [0x01, 0x02, 0x02, 0x04, 0x08, 0x08, 0x10],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '×' | '*' => [0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00],
        '^' => [0x04, 0x0A, 0x11, 0x00, 0x00, 0x00, 0x00],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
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
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        // Space and anything unknown: blank (unknown visible characters as a box).
        ' ' => [0; 7],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

/// Width in pixels of `text` at `scale` (6 px advance per character at scale 1).
pub fn text_width(text: &str, scale: usize) -> usize {
    let n = text.chars().count();
    if n == 0 { 0 } else { (n * 6 - 1) * scale }
}

fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: usize, c: [u8; 3]) {
    let s = scale as i64;
    for (i, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        let ox = x + i as i64 * 6 * s;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 1 {
                    img.fill_rect(ox + col * s, y + row as i64 * s, s, s, c);
                }
            }
        }
    }
}

/// Text rotated a quarter turn counter-clockwise, reading upward from (x, y).
fn draw_text_up(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: usize, c: [u8; 3]) {
    let s = scale as i64;
    for (i, ch) in text.chars().enumerate() {
        let g = glyph(ch);
        let oy = y - i as i64 * 6 * s;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 1 {
                    img.fill_rect(x + row as i64 * s, oy - (col + 1) * s, s, s, c);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hist() -> Histogram2d {
        let (nv, ng) = (64, 32);
        let mut counts = vec![0u64; nv * ng];
        counts[3 * nv + 10] = 1000; // value bin 10, gradient bin 3
        counts[31 * nv + 63] = 1;
        counts[0] = 31;
        Histogram2d {
            value_min: 0.0,
            value_max: 255.0,
            grad_min: 0.0,
            grad_max: 12.5,
            value_bins: nv,
            grad_bins: ng,
            counts,
            outside: 0,
            non_finite: 0,
        }
    }

    #[test]
    fn cells_have_the_colour_of_their_count() {
        let h = hist();
        let opts = PlotOptions {
            title: "blobs".into(),
            ..Default::default()
        };
        let img = plot_histogram_2d(&h, &opts);
        assert_eq!(
            img.pixels.len(),
            img.width as usize * img.height as usize * 3
        );
        // 512 px target: 64 value bins → 8 px each, 32 gradient bins → 16 px each.
        let (left, top, ph) = (86u32, 40u32, 32 * 16u32);
        let at = |v: u32, g: u32| img.get(left + v * 8 + 4, top + ph - (g + 1) * 16 + 8);
        assert_eq!(
            at(10, 3),
            colormap(1.0),
            "the fullest cell is the top colour"
        );
        assert_eq!(at(63, 31), count_colour(1, 1000, true));
        assert_eq!(at(0, 0), count_colour(31, 1000, true));
        assert_eq!(at(20, 20), [0, 0, 0], "empty cells are black");
        // Labels were drawn: ink below the plot and left of it.
        let ink = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1).any(|y| (x0..x1).any(|x| img.get(x, y) == INK))
        };
        assert!(
            ink(left, left + 512, top + ph + 9, top + ph + 17),
            "x tick labels"
        );
        assert!(ink(0, left - 8, top, top + ph), "y tick labels and title");
        assert!(ink(left, left + 512, 0, top - 2), "title");
    }

    #[test]
    fn many_bins_and_empty_histograms_still_render() {
        let mut h = hist();
        h.value_bins = 1024;
        h.grad_bins = 3;
        h.counts = vec![0; 1024 * 3];
        h.counts[5] = 7;
        let img = plot_histogram_2d(
            &h,
            &PlotOptions {
                log: false,
                ..Default::default()
            },
        );
        assert!(img.width > 512 && img.height > 3);
        h.counts.iter_mut().for_each(|c| *c = 0);
        let img = plot_histogram_2d(&h, &PlotOptions::default());
        assert!(img.width > 0);
    }

    #[test]
    fn bars_are_as_tall_as_their_counts() {
        let mut h = Histogram::new(64, -10.0, 10.0);
        h.counts[5] = 400;
        h.counts[20] = 100;
        h.counts[63] = 1;
        for log in [false, true] {
            let opts = PlotOptions {
                log,
                title: "blobs".into(),
                ..Default::default()
            };
            let img = plot_histogram_1d(&h, &opts);
            // 512 px target: 64 bins → 8 px each, 256 px tall; plot area at (86, 40).
            let (left, top, ph) = (86u32, 40u32, 256u32);
            assert_eq!(img.width, 86 + 512 + 24);
            let height = |bin: u32| {
                let x = left + bin * 8 + 4;
                (0..ph).filter(|&y| img.get(x, top + y) == BAR).count() as f64
            };
            let want = |c: f64| {
                if log {
                    c.ln_1p() / 400f64.ln_1p() * 256.0
                } else {
                    c / 400.0 * 256.0
                }
            };
            assert_eq!(height(5), 256.0, "the fullest bin fills the height");
            assert!(
                (height(20) - want(100.0)).abs() <= 1.0,
                "log {log}: {}",
                height(20)
            );
            assert_eq!(
                height(63),
                want(1.0).round().max(1.0),
                "one sample is visible"
            );
            assert_eq!(height(30), 0.0);
            let ink = |x0: u32, x1: u32, y0: u32, y1: u32| {
                (y0..y1).any(|y| (x0..x1).any(|x| img.get(x, y) == INK))
            };
            assert!(
                ink(left, left + 512, top + ph + 9, top + ph + 17),
                "x tick labels"
            );
            assert!(ink(30, left - 8, top, top + ph), "count labels");
            assert!(ink(0, 24, top, top + ph), "y axis title");
            assert!(ink(left, left + 512, 0, top - 2), "title");
        }
        // More bins than pixels, and an empty histogram.
        let mut many = Histogram::new(2000, 0.0, 1.0);
        many.counts[1999] = 3;
        assert!(plot_histogram_1d(&many, &PlotOptions::default()).width >= 500 + 86);
        let empty = Histogram::new(10, 0.0, 0.0);
        assert!(plot_histogram_1d(&empty, &PlotOptions::default()).height > 64);
    }

    #[test]
    fn number_labels() {
        assert_eq!(format_number(0.0), "0");
        assert_eq!(format_number(255.0), "255");
        assert_eq!(format_number(63.75), "63.75");
        assert_eq!(format_number(3.125), "3.125");
        assert_eq!(format_number(1234567.0), "1.23E6");
        assert_eq!(format_number(-0.5), "-0.5");
        assert_eq!(format_number(0.0001), "1E-4");
        assert_eq!(text_width("AB", 2), 22);
    }
}
