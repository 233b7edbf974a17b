//! Shared by the bench binaries (`#[path]`-included: each bench is its own crate).

/// The median and the 99th percentile of `v` (ms); `v` must not be empty.
pub fn p50_p99(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (
        v[v.len() / 2],
        v[((v.len() - 1) as f64 * 0.99).round() as usize],
    )
}
