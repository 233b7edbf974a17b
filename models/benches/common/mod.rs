//! Helpers shared by this crate's bench binaries (`mod common;` in each).

/// The `p` quantile (0..1) of `xs`, nearest rank; sorts `xs`. NaN when empty.
pub fn pct(xs: &mut [f64], p: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    if xs.is_empty() {
        return f64::NAN;
    }
    let i = ((xs.len() - 1) as f64 * p).round() as usize;
    xs[i.min(xs.len() - 1)]
}
