//! The gate per recording (SPEC section 5): what the wearer feels, not what a frame scores. A
//! timeline of gate levels is held against the recording's holds ([`gazegate_recording::truth`]):
//!
//! - *premature*: seconds the gate is on before the grasp (and how many separate times it came on);
//! - *onset*: the first moment on at or after the grasp, minus the grasp; none = *missed*;
//! - *late release*: the last moment on after the release, minus the release;
//! - *dropout*: seconds off between the onset and the release (assistance lost mid-lift);
//! - *never off*: still on at the end, after the last release.
//!
//! Each frame's level holds from its time until the next frame's; the last frame's for one frame
//! period. With several holds, hold `i` owns the time from halfway between the previous release
//! and its grasp to halfway between its release and the next grasp, so each on-second is blamed
//! on one hold. A recording is clean when no hold has a premature frame, every onset is below
//! [`CleanRule::max_onset_s`], every late release below [`CleanRule::max_late_s`], and the gate
//! is not on at the end.

use gazegate_recording::truth::{GraspTruth, Hold};
use serde::Serialize;

/// What counts as clean (SPEC section 5: onset < 0.4 s, late release < 0.6 s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CleanRule {
    /// The latest acceptable onset after the grasp, seconds (exclusive).
    pub max_onset_s: f64,
    /// The latest acceptable end after the release, seconds (exclusive).
    pub max_late_s: f64,
}

impl Default for CleanRule {
    fn default() -> Self {
        Self {
            max_onset_s: 0.4,
            max_late_s: 0.6,
        }
    }
}

/// The gate level of one frame: on from `t_s` until the next frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Level {
    /// The frame's time on the recording's clock.
    pub t_s: f64,
    /// Whether the gate was on after this frame.
    pub on: bool,
}

/// How one hold went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldScore {
    /// The truth.
    pub grasp_s: f64,
    /// The truth.
    pub release_s: f64,
    /// First on at or after the grasp, minus the grasp; `None`: missed (never on while held).
    pub onset_s: Option<f64>,
    /// Seconds on before the grasp, in this hold's share of the timeline.
    pub premature_s: f64,
    /// Separate stretches on that began before the grasp.
    pub premature_count: usize,
    /// Last moment on after the release, minus the release (0: off by the release).
    pub late_s: f64,
    /// Seconds off between the onset and the release.
    pub dropout_s: f64,
}

/// How one recording went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingScore {
    /// The recording's name.
    pub name: String,
    /// Frames scored.
    pub frames: usize,
    /// Where the timeline ends (the last frame's time plus one frame period).
    pub end_s: f64,
    /// Each hold.
    pub holds: Vec<HoldScore>,
    /// Seconds on in a recording without any hold (false assistance throughout).
    pub on_without_hold_s: f64,
    /// The gate was still on at the end, after the last release.
    pub never_off: bool,
    /// Whether it passed [`CleanRule`].
    pub clean: bool,
    /// What failed, in words (empty when clean).
    pub failures: Vec<String>,
}

/// Stretches `[start, end)` during which the gate was on, and the timeline's end.
fn on_runs(levels: &[Level]) -> (Vec<(f64, f64)>, f64) {
    let Some(last) = levels.last() else {
        return (Vec::new(), 0.0);
    };
    // One frame period past the last frame: the median spacing, robust to a dropped frame.
    let mut gaps: Vec<f64> = levels.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    gaps.sort_by(f64::total_cmp);
    let end = last.t_s + gaps.get(gaps.len() / 2).copied().unwrap_or(0.0);
    let mut runs = Vec::new();
    let mut start: Option<f64> = None;
    for (i, l) in levels.iter().enumerate() {
        let next = levels.get(i + 1).map_or(end, |n| n.t_s);
        match (l.on, start) {
            (true, None) => start = Some(l.t_s),
            (false, Some(s)) => {
                runs.push((s, l.t_s));
                start = None;
            }
            _ => {}
        }
        if i + 1 == levels.len()
            && let Some(s) = start
        {
            runs.push((s, next));
        }
    }
    (runs, end)
}

/// Seconds of the runs inside `[a, b)`.
fn on_within(runs: &[(f64, f64)], a: f64, b: f64) -> f64 {
    runs.iter()
        .map(|&(s, e)| (e.min(b) - s.max(a)).max(0.0))
        .sum()
}

/// Score one hold inside its share `[from, to)` of the timeline.
fn score_hold(runs: &[(f64, f64)], hold: Hold, from: f64, to: f64) -> HoldScore {
    let (g, r) = (hold.grasp_s, hold.release_s);
    let premature_s = on_within(runs, from, g);
    let premature_count = runs.iter().filter(|&&(s, e)| s < g && e > from).count();
    let onset_s = runs
        .iter()
        .filter(|&&(s, e)| e > g && s < r)
        .map(|&(s, _)| s.max(g) - g)
        .reduce(f64::min);
    let late_s = runs
        .iter()
        .filter(|&&(s, e)| e > r && s < to)
        .map(|&(_, e)| e.min(to) - r)
        .fold(0.0, f64::max);
    let dropout_s = onset_s.map_or(0.0, |o| {
        let from = g + o;
        (r - from).max(0.0) - on_within(runs, from, r)
    });
    HoldScore {
        grasp_s: g,
        release_s: r,
        onset_s,
        premature_s,
        premature_count,
        late_s,
        dropout_s,
    }
}

/// Score `levels` (in time order) against `holds`.
pub fn score(name: &str, levels: &[Level], holds: &[Hold], rule: CleanRule) -> RecordingScore {
    let (runs, end_s) = on_runs(levels);
    let mut scores = Vec::with_capacity(holds.len());
    for (i, &hold) in holds.iter().enumerate() {
        let from = i.checked_sub(1).map_or(f64::NEG_INFINITY, |p| {
            0.5 * (holds[p].release_s + hold.grasp_s)
        });
        let to = holds
            .get(i + 1)
            .map_or(f64::INFINITY, |n| 0.5 * (hold.release_s + n.grasp_s));
        scores.push(score_hold(&runs, hold, from, to));
    }
    let on_at_end = levels.last().is_some_and(|l| l.on);
    let never_off = on_at_end && holds.last().is_none_or(|h| end_s > h.release_s);
    let on_without_hold_s = if holds.is_empty() {
        on_within(&runs, f64::NEG_INFINITY, f64::INFINITY)
    } else {
        0.0
    };
    let failures = failures(&scores, on_without_hold_s, never_off, rule);
    RecordingScore {
        name: name.to_string(),
        frames: levels.len(),
        end_s,
        holds: scores,
        on_without_hold_s,
        never_off,
        clean: failures.is_empty(),
        failures,
    }
}

/// Score a timeline against a recording's truth.
pub fn score_truth(
    name: &str,
    levels: &[Level],
    truth: &GraspTruth,
    rule: CleanRule,
) -> RecordingScore {
    score(name, levels, &truth.holds, rule)
}

fn failures(holds: &[HoldScore], unheld_on: f64, never_off: bool, rule: CleanRule) -> Vec<String> {
    let mut out = Vec::new();
    let several = holds.len() > 1;
    for (i, h) in holds.iter().enumerate() {
        let which = if several {
            format!("hold {} ", i + 1)
        } else {
            String::new()
        };
        if h.premature_s > 0.0 {
            out.push(format!(
                "{which}premature {:.2} s ({} times)",
                h.premature_s, h.premature_count
            ));
        }
        match h.onset_s {
            None => out.push(format!("{which}missed (never on while held)")),
            Some(o) if o >= rule.max_onset_s => out.push(format!("{which}onset {o:.2} s late")),
            Some(_) => {}
        }
        let last = i + 1 == holds.len();
        if h.late_s >= rule.max_late_s && !(last && never_off) {
            out.push(format!("{which}released {:.2} s late", h.late_s));
        }
    }
    if unheld_on > 0.0 {
        out.push(format!("on {unheld_on:.2} s with no carton held"));
    }
    if never_off {
        out.push("never off".into());
    }
    out
}

/// The levels of a replay's [`crate::Timeline`].
pub fn levels(timeline: &crate::Timeline) -> Vec<Level> {
    timeline
        .rows
        .iter()
        .map(|r| Level {
            t_s: r.decision.timestamp_s,
            on: r.decision.gate() == gazegate_api::v1::GateLevel::On,
        })
        .collect()
}

/// Several recordings together: how many were clean and the spread of each figure.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Aggregate {
    /// Recordings scored.
    pub recordings: usize,
    /// Of them clean.
    pub clean: usize,
    /// Holds over all recordings.
    pub holds: usize,
    /// Holds never on while held.
    pub missed: usize,
    /// Recordings with any premature assistance.
    pub with_premature: usize,
    /// Premature seconds over all recordings.
    pub premature_s: f64,
    /// Premature stretches over all recordings.
    pub premature_count: usize,
    /// Recordings still on at the end.
    pub never_off: usize,
    /// Onsets (of holds not missed): median and worst, seconds.
    pub onset_median_s: Option<f64>,
    /// The worst onset.
    pub onset_max_s: Option<f64>,
    /// Late releases of recordings that did switch off: median and worst.
    pub late_median_s: Option<f64>,
    /// The worst late release.
    pub late_max_s: Option<f64>,
    /// Dropout seconds over all holds.
    pub dropout_s: f64,
}

/// Sum up `scores`.
pub fn aggregate(scores: &[RecordingScore]) -> Aggregate {
    let holds = || scores.iter().flat_map(|s| s.holds.iter());
    let mut onsets: Vec<f64> = holds().filter_map(|h| h.onset_s).collect();
    let mut lates: Vec<f64> = scores
        .iter()
        .filter(|s| !s.never_off)
        .flat_map(|s| s.holds.iter().map(|h| h.late_s))
        .collect();
    Aggregate {
        recordings: scores.len(),
        clean: scores.iter().filter(|s| s.clean).count(),
        holds: holds().count(),
        missed: holds().filter(|h| h.onset_s.is_none()).count(),
        with_premature: scores
            .iter()
            .filter(|s| s.on_without_hold_s > 0.0 || s.holds.iter().any(|h| h.premature_s > 0.0))
            .count(),
        premature_s: holds().map(|h| h.premature_s).sum::<f64>()
            + scores.iter().map(|s| s.on_without_hold_s).sum::<f64>(),
        premature_count: holds().map(|h| h.premature_count).sum(),
        never_off: scores.iter().filter(|s| s.never_off).count(),
        onset_median_s: median(&mut onsets),
        onset_max_s: onsets.last().copied(),
        late_median_s: median(&mut lates),
        late_max_s: lates.last().copied(),
        dropout_s: holds().map(|h| h.dropout_s).sum(),
    }
}

/// The median of `v` (sorted in place); `None` when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    (n > 0).then(|| 0.5 * (v[(n - 1) / 2] + v[n / 2]))
}

/// A text table: one row per recording (onset, premature, late, never off, verdict), then the
/// aggregate line.
pub fn table(scores: &[RecordingScore]) -> String {
    use std::fmt::Write as _;
    let secs = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"));
    let mut out = format!(
        "{:<28} {:>6} {:>9} {:>10} {:>7} {:>9}  {}\n",
        "recording", "holds", "onset s", "premature", "late s", "never off", "verdict"
    );
    for s in scores {
        let onset = s
            .holds
            .iter()
            .map(|h| h.onset_s)
            .reduce(|a, b| match (a, b) {
                (Some(a), Some(b)) => Some(a.max(b)),
                _ => None,
            });
        let premature: f64 =
            s.holds.iter().map(|h| h.premature_s).sum::<f64>() + s.on_without_hold_s;
        let late = s.holds.iter().map(|h| h.late_s).fold(0.0, f64::max);
        let verdict = if s.clean {
            "clean".to_string()
        } else {
            s.failures.join("; ")
        };
        let _ = writeln!(
            out,
            "{:<28} {:>6} {:>9} {:>10} {:>7} {:>9}  {verdict}",
            s.name,
            s.holds.len(),
            onset.map_or_else(|| "missed".to_string(), &secs),
            format!("{premature:.2}"),
            if s.never_off {
                "-".into()
            } else {
                format!("{late:.2}")
            },
            if s.never_off { "yes" } else { "no" },
        );
    }
    let a = aggregate(scores);
    let _ = writeln!(
        out,
        "{} of {} recordings clean; premature in {} ({:.2} s in all), never off in {}, {} of {} holds missed; onset median {} s (worst {}), late release median {} s (worst {})",
        a.clean,
        a.recordings,
        a.with_premature,
        a.premature_s,
        a.never_off,
        a.missed,
        a.holds,
        secs(a.onset_median_s),
        secs(a.onset_max_s),
        secs(a.late_median_s),
        secs(a.late_max_s),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames every 0.04 s from 0 to `end`, on in `[a, b)` for each given stretch.
    fn levels(end: f64, on: &[(f64, f64)]) -> Vec<Level> {
        let n = (end / 0.04).round() as usize;
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.04;
                Level {
                    t_s: t,
                    on: on.iter().any(|&(a, b)| t >= a - 1e-9 && t < b - 1e-9),
                }
            })
            .collect()
    }

    const HOLD: Hold = Hold {
        grasp_s: 2.0,
        release_s: 6.0,
    };

    fn one(end: f64, on: &[(f64, f64)]) -> RecordingScore {
        score("r", &levels(end, on), &[HOLD], CleanRule::default())
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    #[test]
    fn a_gate_on_just_after_the_grasp_and_off_just_after_the_release_is_clean() {
        let s = one(9.0, &[(2.2, 6.4)]);
        let h = s.holds[0];
        assert!(
            close(h.onset_s.unwrap(), 0.2) && close(h.late_s, 0.4),
            "{h:?}"
        );
        assert_eq!(
            (h.premature_s, h.premature_count, h.dropout_s),
            (0.0, 0, 0.0)
        );
        assert!(s.clean && !s.never_off && s.failures.is_empty(), "{s:?}");
    }

    #[test]
    fn early_late_never_off_and_missed_each_fail_and_say_so() {
        // On 0.6 s before the grasp: premature, onset 0 (already on).
        let s = one(9.0, &[(1.4, 6.2)]);
        assert!(close(s.holds[0].premature_s, 0.6) && s.holds[0].onset_s == Some(0.0));
        assert!(
            !s.clean && s.failures[0].contains("premature 0.60 s (1 times)"),
            "{s:?}"
        );
        // Onset too slow, release too late.
        let s = one(9.0, &[(2.44, 6.64)]);
        assert!(close(s.holds[0].onset_s.unwrap(), 0.44) && close(s.holds[0].late_s, 0.64));
        assert_eq!(s.failures.len(), 2, "{:?}", s.failures);
        // Never off: on at the end, and the late figure runs to the end of the timeline.
        let s = one(9.0, &[(2.2, 99.0)]);
        assert!(
            s.never_off && s.failures == ["never off"],
            "{:?}",
            s.failures
        );
        assert!(close(s.holds[0].late_s, 3.0), "{:?}", s.holds[0]);
        // Missed: never on while held, and an on-stretch after the release is late.
        let s = one(9.0, &[(6.5, 7.0)]);
        assert_eq!(s.holds[0].onset_s, None);
        assert!(
            s.failures.iter().any(|f| f.contains("missed")),
            "{:?}",
            s.failures
        );
        assert!(close(s.holds[0].late_s, 1.0));
    }

    #[test]
    fn a_drop_mid_hold_is_a_dropout_and_a_false_start_counts_each_time() {
        let s = one(9.0, &[(0.4, 0.8), (1.0, 1.2), (2.2, 3.0), (4.0, 6.2)]);
        let h = s.holds[0];
        assert_eq!(h.premature_count, 2);
        assert!(
            close(h.premature_s, 0.6) && close(h.dropout_s, 1.0),
            "{h:?}"
        );
    }

    #[test]
    fn with_two_holds_each_on_second_is_blamed_on_the_nearer_hold() {
        let holds = [
            Hold {
                grasp_s: 1.0,
                release_s: 3.0,
            },
            Hold {
                grasp_s: 5.0,
                release_s: 7.0,
            },
        ];
        // On from 1.2 through to 7.2: hold 1 released late (by 1.0 s: up to the midpoint 4.0),
        // hold 2 on prematurely from the midpoint 4.0.
        let s = score(
            "two",
            &levels(9.0, &[(1.2, 7.2)]),
            &holds,
            CleanRule::default(),
        );
        assert!(
            close(s.holds[0].late_s, 1.0) && close(s.holds[1].premature_s, 1.0),
            "{s:?}"
        );
        assert!(close(s.holds[1].onset_s.unwrap(), 0.0) && close(s.holds[1].late_s, 0.2));
        assert!(
            s.failures.iter().any(|f| f.starts_with("hold 1 released")),
            "{:?}",
            s.failures
        );
    }

    #[test]
    fn a_recording_without_holds_counts_every_on_second_as_false_assistance() {
        let s = score(
            "none",
            &levels(5.0, &[(1.0, 2.0)]),
            &[],
            CleanRule::default(),
        );
        assert!(close(s.on_without_hold_s, 1.0) && !s.clean, "{s:?}");
        let s = score("none", &levels(5.0, &[]), &[], CleanRule::default());
        assert!(s.clean, "{s:?}");
    }

    #[test]
    fn the_aggregate_counts_failures_and_spreads() {
        let scores = [
            one(9.0, &[(2.2, 6.4)]),
            one(9.0, &[(1.4, 6.2)]),
            one(9.0, &[(2.2, 99.0)]),
        ];
        let a = aggregate(&scores);
        assert_eq!(
            (a.recordings, a.clean, a.with_premature, a.never_off),
            (3, 1, 1, 1)
        );
        assert!(
            close(a.onset_max_s.unwrap(), 0.2) && close(a.late_max_s.unwrap(), 0.4),
            "{a:?}"
        );
        let text = table(&scores);
        assert!(text.contains("1 of 3 recordings clean"), "{text}");
        assert!(text.contains("never off"), "{text}");
    }
}
