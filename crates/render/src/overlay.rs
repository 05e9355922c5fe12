//! Overlays drawn over a rendered frame: the context's bounding box, the lens box and orientation
//! axes. Lines are walked in full-image pixel coordinates and clipped to the view's window, so a
//! tiled wall draws exactly the pixels the full image would.

use crate::scene::{Frame, Scene, View};
use voltile_core::camera::{Vec3, add, dot, scale, sub};

pub(crate) fn draw(scene: &Scene<'_>, view: &View, frame: &mut Frame) {
    let o = scene.settings.overlays;
    if !(o.bounding_box || o.lens_box || o.axes) {
        return;
    }
    let mut lines: Vec<(Vec3, Vec3, [u8; 4])> = Vec::new();
    if o.bounding_box {
        let (lo, hi) = scene.context.bounds();
        push_box(&mut lines, lo, hi, [220, 220, 220, 255]);
    }
    if o.lens_box
        && let Some(l) = scene.lens
    {
        let (lo, hi) = l.bounds();
        push_box(&mut lines, lo, hi, [255, 210, 0, 255]);
    }
    if o.axes {
        let (lo, hi) = scene.context.bounds();
        let len = 0.25 * (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
        for (a, c) in [[255, 60, 60, 255], [60, 255, 60, 255], [80, 120, 255, 255]]
            .into_iter()
            .enumerate()
        {
            let mut e = lo;
            e[a] += len;
            lines.push((lo, e, c));
        }
    }
    for (a, b, c) in lines {
        line_3d(view, frame, a, b, c);
    }
}

fn push_box(lines: &mut Vec<(Vec3, Vec3, [u8; 4])>, lo: Vec3, hi: Vec3, c: [u8; 4]) {
    let corner = |i: usize| {
        [
            if i & 1 != 0 { hi[0] } else { lo[0] },
            if i & 2 != 0 { hi[1] } else { lo[1] },
            if i & 4 != 0 { hi[2] } else { lo[2] },
        ]
    };
    for i in 0..8 {
        for bit in [1, 2, 4] {
            if i & bit == 0 {
                lines.push((corner(i), corner(i | bit), c));
            }
        }
    }
}

fn line_3d(view: &View, frame: &mut Frame, a: Vec3, b: Vec3, color: [u8; 4]) {
    let cam = &view.camera;
    let Some(basis) = cam.basis() else { return };
    let near = view.frustum.near * 1.0001;
    let (da, db) = (
        dot(sub(a, cam.eye), basis.forward),
        dot(sub(b, cam.eye), basis.forward),
    );
    if da < near && db < near {
        return;
    }
    // Clip against the near plane.
    let (mut a, mut b) = (a, b);
    if da < near {
        a = add(a, scale(sub(b, a), (near - da) / (db - da)));
    } else if db < near {
        b = add(b, scale(sub(a, b), (near - db) / (da - db)));
    }
    let (w, h) = (view.full_width as f64, view.full_height as f64);
    let (Some(pa), Some(pb)) = (
        cam.project(&basis, &view.frustum, a),
        cam.project(&basis, &view.frustum, b),
    ) else {
        return;
    };
    let (mut x0, mut y0, mut x1, mut y1) = (pa.0 * w, pa.1 * h, pb.0 * w, pb.1 * h);
    // Liang–Barsky clip to the full image (with a one-pixel margin).
    let (dx, dy) = (x1 - x0, y1 - y0);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, x0 + 1.0),
        (dx, w + 1.0 - x0),
        (-dy, y0 + 1.0),
        (dy, h + 1.0 - y0),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 || !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
        return;
    }
    (x0, y0, x1, y1) = (x0 + t0 * dx, y0 + t0 * dy, x0 + t1 * dx, y0 + t1 * dy);
    let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
    let win = view.window;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        let (x, y) = ((x0 + (x1 - x0) * t).floor(), (y0 + (y1 - y0) * t).floor());
        if x < win.x as f64 || y < win.y as f64 {
            continue;
        }
        let (lx, ly) = (x as u64 - win.x as u64, y as u64 - win.y as u64);
        if lx >= win.width as u64 || ly >= win.height as u64 {
            continue;
        }
        let k = (ly as usize * win.width as usize + lx as usize) * 4;
        frame.pixels[k..k + 4].copy_from_slice(&color);
    }
}
