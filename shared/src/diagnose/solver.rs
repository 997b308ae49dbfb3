//! Scalar root finding for the trimmed angle of attack (attached flow and past the stall).

/// The step of the numerical derivatives, rad.
const H: f64 = 1e-4;

/// The slope of `f` at `x` from its value there, `fx` (a forward difference: one more
/// evaluation where `f(x)` is needed anyway).
fn forward_slope(f: &impl Fn(f64) -> f64, x: f64, fx: f64) -> f64 {
    (f(x + H) - fx) / H
}

/// A root of `f` near `x0` (Newton with a numerical derivative, steps of at most 0.1 rad,
/// within 0.35 rad of `x0`); `None` when the model is insensitive there or does not reach
/// the value.
#[cfg(test)]
pub(super) fn solve(x0: f64, f: impl Fn(f64) -> f64) -> Option<f64> {
    solve_with_slope(x0, f).map(|(x, _)| x)
}

/// [`solve`] with the last slope it took (NaN when it took none: `x0` was the root).
pub(super) fn solve_with_slope(x0: f64, f: impl Fn(f64) -> f64) -> Option<(f64, f64)> {
    let mut x = x0;
    let mut y = f(x);
    let mut d = f64::NAN;
    for _ in 0..12 {
        if y.abs() < 1e-7 {
            return Some((x, d));
        }
        d = forward_slope(&f, x, y);
        if d.abs() < 1e-3 {
            return None;
        }
        x -= (y / d).clamp(-0.1, 0.1);
        if (x - x0).abs() > 0.35 {
            return None;
        }
        y = f(x);
    }
    (y.abs() < 1e-4).then_some((x, d))
}

/// Past the model's maximum lift by more than this, the wind-triangle AoA says the aircraft
/// is stalled (it is well above the AoA noise, about 0.5 deg).
pub(super) const POST_STALL_MARGIN_RAD: f64 = 0.05;

/// The AoA at which the model's z force `f` (minus the measured one) is zero, on the
/// attached-flow branch, where the z force falls as the AoA grows (more lift), searched near
/// the wind-triangle AoA `x0` (on the post-stall branch instead when `x_branch`, the AoA
/// that decides, is more than [`POST_STALL_MARGIN_RAD`] past the maximum lift: the aircraft
/// is stalled). Past stall
/// the model's force is not monotonic: the root nearest to a noisy wind-triangle AoA would
/// be on whichever branch the noise points to, and a model with an
/// early stall would "explain" the noise. The inverse is therefore single-valued: when the
/// measured force needs more lift than the model can make, the answer is the angle of
/// maximum lift plus the missing force over the attached-flow slope (a continuous penalty,
/// so that a fit cannot gain by lowering the maximum lift below what was flown).
pub(super) fn solve_attached(
    x0: f64,
    x_branch: f64,
    f: impl Fn(f64) -> f64,
) -> Option<(f64, bool)> {
    let slope = |x: f64| (f(x + H) - f(x - H)) / (2.0 * H);
    // a point on the attached branch at or below x0
    let mut lo = x0;
    let mut y_lo = f(lo);
    let mut d_lo = forward_slope(&f, lo, y_lo);
    while d_lo >= -1e-3 {
        lo -= 0.02;
        if x0 - lo > 0.35 {
            return None;
        }
        y_lo = f(lo);
        d_lo = forward_slope(&f, lo, y_lo);
    }
    // a wind-triangle AoA clearly past the model's maximum lift (more than the AoA noise):
    // the aircraft is stalled, and the root is on the post-stall branch. The peak (the
    // first angle above `lo` where the slope turns) is more than the margin below the
    // deciding AoA when the slope has turned there: it is searched between the two then
    let turned = x_branch - POST_STALL_MARGIN_RAD;
    let g = |m: f64| slope(m) + 1e-3;
    let g_turned = if turned > lo { g(turned) } else { f64::NAN };
    if g_turned >= 0.0 {
        let peak = bracketed_root((lo, g(lo)), (turned, g_turned), &g);
        let f_peak = f(peak);
        if f_peak <= 0.0 {
            // up from the peak to where the model's lift falls below the measured one; none
            // once the lift grows again (the flat plate's, beyond the post-stall dip)
            let (mut hi, mut f_hi) = (peak, f_peak);
            while f_hi <= 0.0 && hi - x0 <= 0.35 {
                let before = f_hi;
                hi += 0.02;
                f_hi = f(hi);
                if f_hi < before {
                    break;
                }
            }
            if f_hi > 0.0 {
                return Some((bracketed_root((peak, f_peak), (hi, f_hi), &f), true));
            }
        }
    }
    // Newton from there while the slope stays negative (`d` is the slope at `x`)
    let (mut x, mut d, mut y) = (lo, d_lo, y_lo);
    for _ in 0..12 {
        if y.abs() < 1e-7 {
            return Some((x, false));
        }
        let next = x - (y / d).clamp(-0.1, 0.1);
        let y_next = f(next);
        let d_next = forward_slope(&f, next, y_next);
        if d_next >= -1e-3 {
            break; // past the maximum lift: bracket below
        }
        (x, d, y) = (next, d_next, y_next);
        if (x - x0).abs() > 0.35 {
            return None;
        }
    }
    if y.abs() < 1e-4 {
        return Some((x, false)); // (the slope at `x` is negative)
    }
    // the angle of maximum lift: slope changes sign between a and b
    let mut a = lo.min(x);
    while f(a) < 0.0 {
        // the measured force needs less lift than at `a`: go lower on the branch
        a -= 0.05;
        if x0 - a > 0.5 {
            return None;
        }
    }
    let (mut b, mut g_b) = (a, g(a));
    let mut below = (a, g_b);
    while g_b < 0.0 {
        below = (b, g_b);
        b += 0.02;
        if b - x0 > 0.6 {
            return None;
        }
        g_b = g(b);
    }
    let peak = bracketed_root(below, (b, g_b), &g);
    let f_peak = f(peak);
    if f_peak <= 0.0 {
        // the root is on the branch below the peak (f falls with x there)
        let mut lo = lo.min(peak - 1e-6);
        let mut f_lo = f(lo);
        while f_lo < 0.0 {
            lo -= 0.05;
            if x0 - lo > 0.5 {
                return None;
            }
            f_lo = f(lo);
        }
        return Some((bracketed_root((lo, f_lo), (peak, f_peak), &f), false));
    }
    let s_ref = slope(peak - 0.1);
    (s_ref < -1e-3).then(|| (peak + f_peak / -s_ref, false))
}

/// The root of `f` between `a` and `b`, given with their values of opposite signs (or one
/// zero): regula falsi in its Illinois form, superlinear where bisection gains one bit per
/// evaluation, the bracket kept; to 1e-12 rad, or the bracket's middle after 60 steps.
pub(super) fn bracketed_root(
    (mut a, mut fa): (f64, f64),
    (mut b, mut fb): (f64, f64),
    f: &impl Fn(f64) -> f64,
) -> f64 {
    if fa == 0.0 {
        return a;
    }
    if fb == 0.0 {
        return b;
    }
    // which end was kept last: the Illinois step halves its value when it is kept twice
    let mut kept = 0i8;
    for _ in 0..60 {
        let c = (a * fb - b * fa) / (fb - fa);
        let fc = f(c);
        if fc == 0.0 || (b - a).abs() < 1e-12 || !c.is_finite() {
            return if c.is_finite() { c } else { 0.5 * (a + b) };
        }
        if (fc > 0.0) == (fb > 0.0) {
            (b, fb) = (c, fc);
            if kept == 1 {
                fa *= 0.5;
            }
            kept = 1;
        } else {
            (a, fa) = (c, fc);
            if kept == -1 {
                fb *= 0.5;
            }
            kept = -1;
        }
        if fc.abs() < 1e-13 {
            return c;
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::aero::stall_blend;
    use std::cell::Cell;

    /// `n` halvings of `[a, b]`, the lower end kept where `low(m)` holds: the final bracket.
    fn bisect(mut a: f64, mut b: f64, n: usize, low: impl Fn(f64) -> bool) -> (f64, f64) {
        for _ in 0..n {
            let m = 0.5 * (a + b);
            if low(m) {
                a = m;
            } else {
                b = m;
            }
        }
        (a, b)
    }

    /// The z specific force minus a measured one for a lift curve of the seed's form
    /// (linear, blended into the flat plate past 0.25 rad), at 400 Pa over 1.6 kg/m^2.
    fn z_force(measured: f64) -> impl Fn(f64) -> f64 {
        move |a: f64| {
            let s = stall_blend(a, 50.0, 0.25);
            let cl = (1.0 - s) * (0.3 + 5.0 * a) + s * 2.0 * a.signum() * a.sin().powi(2) * a.cos();
            -250.0 * cl - measured
        }
    }

    /// The root of `f` near `x` by a fine scan then bisection: the reference.
    fn scanned_root(f: &impl Fn(f64) -> f64, from: f64, to: f64) -> f64 {
        let n = 20_000;
        let x = |i: usize| from + (to - from) * i as f64 / n as f64;
        let i = (0..n)
            .find(|&i| (f(x(i)) > 0.0) != (f(x(i + 1)) > 0.0))
            .expect("a sign change in the scan");
        let (a, b) = bisect(x(i), x(i + 1), 50, |m| (f(m) > 0.0) == (f(x(i)) > 0.0));
        0.5 * (a + b)
    }

    #[test]
    fn the_bracketed_root_is_the_bisection_one_in_fewer_evaluations() {
        let calls = Cell::new(0usize);
        for measured in [-200.0, -80.0, 10.0] {
            let f = z_force(measured);
            let counted = |x: f64| {
                calls.set(calls.get() + 1);
                f(x)
            };
            let reference = scanned_root(&f, -0.3, 0.2);
            calls.set(0);
            let r = bracketed_root((-0.3, f(-0.3)), (0.2, f(0.2)), &counted);
            assert!((r - reference).abs() < 1e-10, "{r} against {reference}");
            assert!(calls.get() <= 20, "{} evaluations", calls.get());
        }
        // a zero at either end is that end
        let f = |x: f64| x - 1.0;
        assert_eq!(bracketed_root((1.0, 0.0), (3.0, 2.0), &f), 1.0);
    }

    #[test]
    fn the_attached_root_and_the_post_stall_one_are_the_scanned_ones() {
        // attached flow: the root below the maximum lift, from a wind-triangle AoA near it
        for (measured, x0) in [(-150.0, 0.05), (-250.0, 0.1), (-60.0, -0.05)] {
            let f = z_force(measured);
            let reference = scanned_root(&f, -0.3, 0.2);
            let (a, stalled) = solve_attached(x0, x0, &f).expect("an attached root");
            assert!(!stalled);
            assert!((a - reference).abs() < 1e-8, "{a} against {reference}");
            assert!(f(a).abs() < 1e-4);
        }
        // a wind-triangle AoA well past the maximum lift (0.20 rad here): the root on the
        // branch beyond it
        let f = z_force(-250.0);
        let (a, stalled) = solve_attached(0.27, 0.27, &f).expect("a post-stall root");
        assert!(stalled);
        let reference = scanned_root(&f, 0.2, 0.3);
        assert!((a - reference).abs() < 1e-8, "{a} against {reference}");
        // the same force from a wind-triangle AoA below the peak: the attached root
        let attached = scanned_root(&f, -0.3, 0.2);
        let (a, stalled) = solve_attached(0.12, 0.12, &f).expect("an attached root");
        assert!(!stalled);
        assert!((a - attached).abs() < 1e-8);
        // the branch is the deciding AoA's, not the instant's own
        let (a, stalled) = solve_attached(0.12, 0.27, &f).expect("a post-stall root");
        assert!(stalled && (a - reference).abs() < 1e-8, "{a}");
        let (a, stalled) = solve_attached(0.27, 0.12, &f).expect("an attached root");
        assert!(!stalled && (a - attached).abs() < 1e-8, "{a}");
        // within the margin past the peak: still the attached branch
        let (a, stalled) = solve_attached(0.22, 0.22, &f).expect("an attached root");
        assert!(!stalled && (a - attached).abs() < 1e-8, "{a}");
    }

    #[test]
    fn a_force_beyond_the_maximum_lift_is_penalised_past_the_peak() {
        // more lift than the curve makes anywhere: the angle past the peak grows with the
        // missing force (continuous, so a fit cannot gain by losing the maximum lift)
        let max_lift = (0..4000)
            .map(|i| -z_force(0.0)(i as f64 * 1e-4))
            .fold(f64::MIN, f64::max);
        let a1 = solve_attached(0.15, 0.15, z_force(-max_lift - 10.0)).expect("penalty");
        let a2 = solve_attached(0.15, 0.15, z_force(-max_lift - 20.0)).expect("penalty");
        assert!(!a1.1 && !a2.1);
        assert!(a2.0 > a1.0 && a1.0 > 0.15, "{a1:?} {a2:?}");
    }

    #[test]
    fn the_sideslip_root_of_a_linear_force() {
        let f = |b: f64| -40.0 * b - 1.5;
        let b = solve(0.0, f).expect("a root");
        assert!((b + 1.5 / 40.0).abs() < 1e-9);
        // insensitive: no root
        assert!(solve(0.0, |_| 1.0).is_none());
    }
}
