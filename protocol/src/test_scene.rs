//! Deterministic synthetic camera images for tests and benches: a procedurally drawn desk
//! (a lit wall with a soft window patch, a wood-grain desk top in perspective, a folded blue
//! woven cloth, a book with sharp edges and text-like marks, a shaded apple with a highlight,
//! stem and soft shadow, and per-pixel sensor noise), and PSNR to compare images.
//!
//! The scene has the mix of smooth gradients, hard edges, fine texture and noise that camera
//! frames have, so JPEG timings and sizes measured on it are representative (flat colour is
//! unrealistically cheap, pure noise unrealistically expensive).
//!
//! Behind the `test-support` feature, which tests and benches enable in their
//! `[dev-dependencies]`. Must not: be mistaken for camera data (nothing here is a real image),
//! or be relied on by library code; [`psnr`] panics on unequal lengths, as a test helper may.

/// The desk scene as row-major RGB8, any size (layout scales with the image).
pub fn desk_scene(width: u32, height: u32) -> Vec<u8> {
    render(width, height, 0.0, 1)
}

/// A stereo pair of the desk scene: the right eye sees each layer shifted by a
/// depth-dependent disparity (far wall least, apple most) and has its own sensor noise.
pub fn stereo_pair(width: u32, height: u32) -> (Vec<u8>, Vec<u8>) {
    (render(width, height, 0.0, 1), render(width, height, 1.0, 2))
}

/// Peak signal-to-noise ratio in dB between two equally long 8-bit buffers
/// (`f64::INFINITY` when identical). Panics if the lengths differ: a test helper.
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len(), "psnr: buffers differ in length");
    let sse: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum();
    if sse == 0.0 {
        return f64::INFINITY;
    }
    let mse = sse / a.len() as f64;
    10.0 * (255.0 * 255.0 / mse).log10()
}

fn hash(x: i32, y: i32, seed: u32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ seed.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    h
}

fn unit(h: u32) -> f32 {
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Smooth value noise in `[0, 1]`.
fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i32, yf as i32);
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let c = |dx, dy| unit(hash(xi + dx, yi + dy, seed));
    let top = c(0, 0) + (c(1, 0) - c(0, 0)) * tx;
    let bottom = c(0, 1) + (c(1, 1) - c(0, 1)) * tx;
    top + (bottom - top) * ty
}

/// Fractal value noise in about `[0, 1]`.
fn fbm(x: f32, y: f32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut freq) = (0.0, 0.5, 1.0);
    for octave in 0..4 {
        sum += amp * value_noise(x * freq, y * freq, seed + octave);
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / 0.9375
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

const HORIZON: f32 = 0.42;

/// `eye` is 0 for the left camera and 1 for the right; `noise_seed` picks the sensor noise.
fn render(width: u32, height: u32, eye: f32, noise_seed: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity(width as usize * height as usize * 3);
    let aspect = width as f32 / height.max(1) as f32;
    for y in 0..height {
        for x in 0..width {
            // Pixel centres in [0, 1); `ax` is the x coordinate in height units.
            let u = (x as f32 + 0.5) / width as f32;
            let v = (y as f32 + 0.5) / height as f32;
            let rgb = scene(u, v, aspect, eye, x, y);
            let n = hash(x as i32, y as i32, 0x5eed ^ noise_seed);
            for (c, &value) in rgb.iter().enumerate() {
                // Triangular sensor noise of about ±5 levels, independent per channel.
                let a = unit(n.rotate_left(8 * c as u32));
                let b = unit(n.rotate_left(8 * c as u32 + 4).wrapping_mul(0x9e37_79b9));
                let noisy = value + (a + b - 1.0) * 5.0;
                out.push(noisy.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    out
}

fn scene(u: f32, v: f32, aspect: f32, eye: f32, px: u32, py: u32) -> [f32; 3] {
    if v < HORIZON {
        wall(u + eye * 0.004, v, aspect)
    } else {
        desk_layer(u, v, aspect, eye, px, py)
    }
}

fn wall(u: f32, v: f32, aspect: f32) -> [f32; 3] {
    let top = [205.0, 196.0, 178.0];
    let low = [150.0, 140.0, 124.0];
    let mut c = mix(top, low, v / HORIZON);
    // Plaster blotches.
    let blotch = fbm(u * aspect * 5.0, v * 5.0, 11) - 0.5;
    c = scale(c, 1.0 + blotch * 0.12);
    // Soft window light patch.
    let wx = smoothstep(0.12, 0.16, u) * (1.0 - smoothstep(0.34, 0.38, u));
    let wy = smoothstep(0.04, 0.08, v) * (1.0 - smoothstep(0.30, 0.34, v));
    c = mix(c, [240.0, 238.0, 228.0], wx * wy * 0.7);
    // Window mullion: thin hard-edged dark bar.
    if wx * wy > 0.5 && (u - 0.25).abs() < 0.003 {
        c = scale(c, 0.55);
    }
    // Shadow under the desk edge.
    scale(c, 1.0 - 0.25 * smoothstep(HORIZON - 0.05, HORIZON, v))
}

fn desk_layer(u: f32, v: f32, aspect: f32, eye: f32, px: u32, py: u32) -> [f32; 3] {
    // Nearer rows (bottom) have larger disparity.
    let depth_t = (v - HORIZON) / (1.0 - HORIZON);
    let ud = u + eye * (0.008 + 0.02 * depth_t);
    // Perspective-ish desk coordinates.
    let z = 1.0 / (v - HORIZON + 0.08);
    let (dx, dz) = ((ud - 0.5) * z * aspect, z);
    let grain = fbm(dx * 0.6, dz * 3.0, 21);
    let rings = (dx * 9.0 + grain * 7.0).sin() * 0.5 + 0.5;
    let mut c = mix(
        [118.0, 76.0, 44.0],
        [168.0, 118.0, 72.0],
        rings * 0.8 + grain * 0.2,
    );
    // Dark desk front edge line, a hard edge.
    if (v - HORIZON).abs() < 0.006 {
        c = [60.0, 40.0, 26.0];
    }
    // Lighting falls off towards the front.
    c = scale(c, 1.05 - 0.25 * depth_t);

    let ax = ud * aspect;
    // Apple shadow on the desk (soft ellipse, offset down-right).
    let (acx, acy, ar) = (0.55 * aspect, 0.66, 0.11);
    let (sx, sy) = (
        (ax - acx - 0.05) / (ar * 1.3),
        (v - acy - 0.08) / (ar * 0.45),
    );
    let shadow = 1.0 - smoothstep(0.6, 1.1, (sx * sx + sy * sy).sqrt());
    c = scale(c, 1.0 - 0.45 * shadow);

    c = cloth(ud, v, aspect, px, py, c);
    c = book(ud, v, aspect, c);
    apple(u + eye * 0.035, v, aspect, acx, acy, ar, c)
}

fn cloth(u: f32, v: f32, aspect: f32, px: u32, py: u32, under: [f32; 3]) -> [f32; 3] {
    // A skewed quadrilateral: x range shifts with v.
    let left = 0.06 + (v - 0.55) * 0.15;
    let right = 0.40 + (v - 0.55) * 0.25;
    if !(0.55..=0.97).contains(&v) || u < left || u > right {
        return under;
    }
    // Soft-ish edge mask (about one pixel of anti-aliasing at 720p).
    let edge = smoothstep(0.0, 0.002, u - left)
        * smoothstep(0.0, 0.002, right - u)
        * smoothstep(0.0, 0.003, v - 0.55)
        * smoothstep(0.0, 0.003, 0.97 - v);
    let ax = u * aspect;
    // Folds: low-frequency shading along a diagonal, perturbed by noise.
    let fold = ((ax + v) * 28.0 + fbm(ax * 3.0, v * 3.0, 31) * 5.0).sin();
    let shade = 0.78 + 0.22 * fold;
    // Weave: alternating warp and weft every 2 px (in pixel space, like real fabric
    // seen up close), slightly irregular.
    let warp = ((px / 2) + (py / 2)) & 1 == 0;
    let jitter = unit(hash(px as i32 / 2, py as i32 / 2, 41)) * 0.1;
    let base = if warp {
        [52.0, 78.0, 150.0]
    } else {
        [70.0, 98.0, 172.0]
    };
    let c = scale(base, shade * (0.95 + jitter));
    mix(under, c, edge)
}

fn book(u: f32, v: f32, aspect: f32, under: [f32; 3]) -> [f32; 3] {
    let (x0, x1, y0, y1) = (0.66, 0.90, 0.50, 0.64);
    let spine = 0.025;
    if u < x0 || u > x1 || v < y0 || v > y1 + spine {
        return under;
    }
    if v > y1 {
        // Front face of the pages: pale with thin horizontal lines.
        let line = ((v - y1) * 900.0).sin() > 0.6;
        return if line {
            [190.0, 184.0, 170.0]
        } else {
            [228.0, 224.0, 212.0]
        };
    }
    // Cover: deep red with a gradient, a title block of text-like marks.
    let t = (u - x0) / (x1 - x0);
    let mut c = mix([120.0, 22.0, 30.0], [160.0, 40.0, 44.0], t);
    let (cx, cy) = ((u - x0) * aspect * 180.0, (v - y0) * 180.0);
    let (col, row) = (cx.floor() as i32, cy.floor() as i32);
    let in_block = (3..=22).contains(&col) && (4..=14).contains(&row) && row % 3 != 0;
    // Four cells in five carry a mark (`is_multiple_of` is newer than the MSRV, 1.85).
    let blank = hash(col, row, 51) % 5;
    if in_block && blank != 0 {
        let (fx, fy) = (cx - col as f32, cy - row as f32);
        if fx > 0.15 && fx < 0.8 && fy > 0.1 && fy < 0.9 {
            c = [236.0, 210.0, 120.0];
        }
    }
    c
}

fn apple(u: f32, v: f32, aspect: f32, cx: f32, cy: f32, r: f32, under: [f32; 3]) -> [f32; 3] {
    let ax = u * aspect;
    let (dx, dy) = ((ax - cx) / r, (v - cy) / (r * 0.95));
    let d = (dx * dx + dy * dy).sqrt();
    // Stem: a short dark-brown slanted bar above the top.
    let (sx, sy) = (dx - 0.08 - (dy + 1.0) * 0.3, dy + 1.05);
    if sx.abs() < 0.05 && (-0.25..=0.1).contains(&sy) {
        return [78.0, 52.0, 30.0];
    }
    if d > 1.0 {
        return under;
    }
    // Lambert-ish shading from the top left, plus streaks and a specular highlight.
    let nz = (1.0 - d * d).max(0.0).sqrt();
    let light = (-0.45 * dx - 0.55 * dy + 0.7 * nz).max(0.0);
    let streak = fbm(dx * 2.0, dy * 14.0, 61);
    let base = mix([150.0, 18.0, 22.0], [205.0, 55.0, 35.0], streak);
    let base = mix(
        base,
        [170.0, 150.0, 40.0],
        smoothstep(0.55, 0.95, -dy * 0.6 + 0.2),
    );
    let mut c = scale(base, 0.25 + 0.85 * light);
    let (hx, hy) = (dx + 0.35, dy + 0.4);
    let spec = 1.0 - smoothstep(0.05, 0.2, (hx * hx + hy * hy).sqrt());
    c = mix(c, [250.0, 245.0, 240.0], spec * 0.85);
    // Anti-aliased rim.
    let edge = smoothstep(0.0, 0.015, 1.0 - d);
    mix(under, c, edge)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_is_deterministic_and_textured() {
        let a = desk_scene(320, 180);
        assert_eq!(a, desk_scene(320, 180));
        assert_eq!(a.len(), 320 * 180 * 3);
        // Not flat: many distinct values and a wide range in every channel.
        for c in 0..3 {
            let ch: Vec<u8> = a.iter().skip(c).step_by(3).copied().collect();
            let (lo, hi) = (*ch.iter().min().unwrap(), *ch.iter().max().unwrap());
            assert!(hi - lo > 150, "channel {c} range {lo}..{hi}");
        }
        let (l, r) = stereo_pair(320, 180);
        assert_eq!(l, a);
        assert_ne!(l, r);
    }
}
