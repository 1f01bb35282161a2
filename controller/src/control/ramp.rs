//! The smoothstep transition used for the assistance torque (over T_tau) and the admittance
//! stiffness (over T_K), SPEC 6:
//!
//! ```text
//! s(u)   = u^2 (3 - 2u),  u = clamp((t - t_switch) / T, 0, 1)
//! y(t)   = y0 + s(u) (target(t) - y0)     y0 = y at the switching instant
//! ```
//! The ramp starts from the value the output had when the target switched, so the output is
//! continuous however often the target changes; the target may keep moving during the ramp
//! (tau_ref follows theta), and once u = 1 the output tracks it exactly.

/// `s(u) = u^2 (3 - 2u)` on [0, 1], clamped outside.
pub fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// A smoothstep ramp from the value at the last switch towards a (possibly moving) target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    duration_s: f64,
    start: f64,
    elapsed_s: f64,
    output: f64,
}

impl Ramp {
    /// A ramp of `duration_s` resting at `initial`.
    pub fn new(duration_s: f64, initial: f64) -> Self {
        Self {
            duration_s,
            start: initial,
            elapsed_s: duration_s,
            output: initial,
        }
    }

    /// The target switched now: restart from the current output.
    pub fn retarget(&mut self) {
        self.start = self.output;
        self.elapsed_s = 0.0;
    }

    /// Advance by `dt_s` towards `target`; returns the new output.
    pub fn update(&mut self, target: f64, dt_s: f64) -> f64 {
        self.elapsed_s = (self.elapsed_s + dt_s).min(self.duration_s);
        let s = smoothstep(self.elapsed_s / self.duration_s);
        self.output = self.start + s * (target - self.start);
        self.output
    }

    /// The latest output.
    pub fn output(&self) -> f64 {
        self.output
    }

    /// Whether the last switch's ramp has finished.
    pub fn is_settled(&self) -> bool {
        self.elapsed_s >= self.duration_s
    }

    /// Back to rest at `value` (lifecycle `stop`).
    pub fn reset(&mut self, value: f64) {
        *self = Self::new(self.duration_s, value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    macro_rules! smoothstep_case {
        ($($name:ident: $u:expr => $s:expr;)*) => {$(
            #[test]
            fn $name() {
                // Expected values by hand from u^2 (3 - 2u).
                assert!((smoothstep($u) - $s).abs() < 1e-12, "s({}) = {}", $u, smoothstep($u));
            }
        )*};
    }

    smoothstep_case! {
        smoothstep_is_zero_at_the_start: 0.0 => 0.0;
        smoothstep_is_half_at_the_middle: 0.5 => 0.5;
        smoothstep_at_a_quarter_is_five_thirty_seconds: 0.25 => 0.15625;
        smoothstep_is_one_at_the_end: 1.0 => 1.0;
        smoothstep_clamps_below: -3.0 => 0.0;
        smoothstep_clamps_above: 7.0 => 1.0;
    }

    #[test]
    fn a_ramp_starts_from_its_value_at_the_switch_and_reaches_the_target_after_t() {
        let mut r = Ramp::new(0.8, 0.0);
        r.update(10.0, 0.001);
        assert_eq!(r.output(), 10.0, "a settled ramp tracks its target");
        r.retarget();
        let first = r.update(-5.0, 0.001);
        assert!(
            (first - 10.0).abs() < 0.001,
            "no jump at the switching instant: {first}"
        );
        for _ in 0..398 {
            r.update(-5.0, 0.001);
        }
        assert!((r.update(-5.0, 0.001) - 2.5).abs() < 1e-9, "halfway at T/2");
        for _ in 0..400 {
            r.update(-5.0, 0.001);
        }
        assert!(r.is_settled());
        assert!((r.output() + 5.0).abs() < 1e-12);
    }
}
