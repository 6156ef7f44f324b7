//! The paper's claims, each read from the experiments' summaries as one statistic with its
//! 95 % interval and given a verdict by one rule ([`Verdict::of`]); the claims the experiments
//! do not test are listed as such. Built from the summaries' JSON, as written to disk, so that
//! `paprl claims docs/results` and a test can check the committed report against the committed
//! summaries without running anything.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;
use serde_json::Value;

use crate::preset::BUILTIN;
use crate::stats::Estimate;

/// On which side of zero the claim puts its statistic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    Above,
    Below,
}

/// What the data say of a claim.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    Held,
    NotHeld,
    Inconclusive,
}

/// The rule, stated once: a claim is **held** when the 95 % interval of its statistic lies
/// wholly on the claimed side of zero, **not held** when it lies wholly on the other side, and
/// **inconclusive** when it contains zero.
pub const RULE: &str = "held: the 95 % interval of the statistic lies wholly on the claimed side of 0; \
not held: wholly on the other side; inconclusive: the interval contains 0";

impl Verdict {
    pub fn of(e: &Estimate, side: Side) -> Verdict {
        let (for_, against) = match side {
            Side::Above => (e.lo > 0.0, e.hi < 0.0),
            Side::Below => (e.hi < 0.0, e.lo > 0.0),
        };
        if for_ {
            Verdict::Held
        } else if against {
            Verdict::NotHeld
        } else {
            Verdict::Inconclusive
        }
    }

    fn word(self) -> &'static str {
        match self {
            Verdict::Held => "held",
            Verdict::NotHeld => "**not held**",
            Verdict::Inconclusive => "inconclusive",
        }
    }
}

/// One claim tested on one preset.
#[derive(Clone, Debug, Serialize)]
pub struct Claim {
    /// Where the paper makes it: `"Fig. 3"`, `"Fig. 4"`, `"transfer"`, `"many objects"`.
    pub figure: &'static str,
    pub claim: String,
    pub preset: String,
    /// The statistic in words.
    pub statistic: String,
    /// Where it is in the preset's summary (a JSON pointer).
    pub pointer: String,
    pub side: Side,
    pub estimate: Estimate,
    pub verdict: Verdict,
}

/// Claims the paper makes that no preset here tests.
pub const UNTESTED: [&str; 2] = [
    "the conclusion: the number of objects can be arbitrarily large (the presets here learn with \
     up to eight; `paprl bench objects` and the 256-process load test measure worlds of hundreds, \
     without learning claims)",
    "Fig. 4: the paper's added objects are arc walls (`fig4-add-remove` adds rotating walls: no \
     four-slot scene of arcs has been measured solvable)",
];

fn estimate_at(v: &Value, pointer: &str) -> Option<Estimate> {
    let e = v.pointer(pointer)?;
    Some(Estimate { value: e.get("value")?.as_f64()?, lo: e.get("lo")?.as_f64()?, hi: e.get("hi")?.as_f64()? })
}

fn index_where(list: Option<&Value>, pred: impl Fn(&Value) -> bool) -> Option<usize> {
    list?.as_array()?.iter().position(pred)
}

fn v_methods(summary: &Value) -> Vec<Value> {
    summary.get("methods").and_then(Value::as_array).cloned().unwrap_or_default()
}

fn is(v: &Value, key: &str, want: &str) -> bool {
    v.get(key).and_then(Value::as_str) == Some(want)
}

/// The claims of one summary (`summary` as `experiment` writes it; its preset's name decides
/// which of the paper's claims apply).
pub fn of_summary(summary: &Value) -> Vec<Claim> {
    let name = summary.pointer("/preset/name").and_then(Value::as_str).unwrap_or_default().to_string();
    let mut out = Vec::new();
    let mut push = |figure, claim: String, statistic: String, pointer: Option<String>, side| {
        if let Some(pointer) = pointer
            && let Some(estimate) = estimate_at(summary, &pointer)
        {
            let verdict = Verdict::of(&estimate, side);
            out.push(Claim { figure, claim, preset: name.clone(), statistic, pointer, side, estimate, verdict });
        }
    };
    let ordering = |a: &str, b: &str, field: &str| {
        index_where(summary.get("orderings"), |o| is(o, "better", a) && is(o, "worse", b))
            .map(|i| format!("/orderings/{i}/{field}"))
    };
    let dqn = if name.starts_with("fig3-single") || name == "fig3-wide-arc" { "DQN" } else { "MO-DQN" };
    match name.as_str() {
        "fig3-single-rotating"
        | "fig3-single-arc"
        | "fig3-two-rotating"
        | "fig3-two-arc"
        | "mixed"
        | "fig3-wide-arc" => {
            for (m, label) in [("pap-offline", "PaP-offline"), ("pap-online", "PaP-online")] {
                push(
                    "Fig. 3",
                    format!("{label} ends above {dqn}"),
                    format!("final 500 episodes' mean, {m} − dqn, paired"),
                    ordering(m, "dqn", "paired_difference"),
                    Side::Above,
                );
            }
            // Seeds that never reach 80 % of the oracle count the whole run; when no seed of
            // either method reaches it the difference is zero by construction, and says so.
            let reaching = |m: &str| {
                v_methods(summary)
                    .iter()
                    .find(|x| is(x, "method", m))
                    .and_then(|x| x.get("seeds_reaching_80pct")?.as_u64())
                    .unwrap_or(0)
            };
            let to_80 = |a: &str, b: &str| {
                let none = if reaching(a) == 0 && reaching(b) == 0 { " (no seed of either reaches 80 %)" } else { "" };
                format!("episodes to 80 % of the oracle, {a} − {b}, paired{none}")
            };
            push(
                "Fig. 3",
                "PaP-offline is more sample-efficient than PaP-online".into(),
                to_80("pap-offline", "pap-online"),
                ordering("pap-offline", "pap-online", "paired_episodes_to_80pct"),
                Side::Below,
            );
            push(
                "Fig. 3",
                format!("{dqn} improves more slowly than PaP"),
                to_80("pap-online", "dqn"),
                ordering("pap-online", "dqn", "paired_episodes_to_80pct"),
                Side::Below,
            );
            if dqn == "MO-DQN" {
                push(
                    "Fig. 3",
                    "PaP-offline ends above PaP-online".into(),
                    "final 500 episodes' mean, pap-offline − pap-online, paired".into(),
                    ordering("pap-offline", "pap-online", "paired_difference"),
                    Side::Above,
                );
            }
        }
        "fig4-add-remove" => {
            let changes = summary.get("changes").and_then(Value::as_array).cloned().unwrap_or_default();
            for (i, c) in changes.iter().enumerate() {
                let joined = c.get("joined").and_then(Value::as_array).is_some_and(|j| !j.is_empty());
                let after = c.get("after").and_then(Value::as_u64).unwrap_or(0);
                if !joined || after == 0 {
                    continue;
                }
                // The paper's claim is the rate; beyond the paper, where the level goes.
                for (field, beyond) in [("slope_change", false), ("improvement", true)] {
                    for (m, label) in [("pap-offline", "PaP-offline"), ("pap-online", "PaP-online"), ("dqn", "MO-DQN")]
                    {
                        let j = index_where(c.get("methods"), |x| is(x, "method", m));
                        let (claim, statistic) = if beyond {
                            (
                                format!(
                                    "beyond the paper: {label}'s world scores more after the addition at {after} than before"
                                ),
                                format!("{m}: mean of the 300 episodes after − the 300 before"),
                            )
                        } else {
                            (
                                format!("{label} improves faster after the addition at {after}"),
                                format!("{m}: slope of the 300 episodes after − of the 300 before, per 1000 episodes"),
                            )
                        };
                        let pointer = j.map(|j| format!("/changes/{i}/methods/{j}/{field}/mean"));
                        push("Fig. 4", claim, statistic, pointer, Side::Above);
                    }
                }
            }
            for b in ["pap-online", "dqn"] {
                push(
                    "Fig. 4",
                    format!("PaP-offline ends above {}", if b == "dqn" { "MO-DQN" } else { "PaP-online" }),
                    format!("final 500 episodes' mean, pap-offline − {b}, paired"),
                    ordering("pap-offline", b, "paired_difference"),
                    Side::Above,
                );
            }
        }
        many if many.starts_with(MANY) => {
            let n = many[MANY.len()..].to_string();
            let dqn = if n == "1" { "DQN" } else { "MO-DQN" };
            let walls = if n == "1" { "1 wall".to_string() } else { format!("{n} walls") };
            for (a, b, label) in [
                ("pap-offline", "dqn", format!("PaP-offline ends above {dqn}")),
                ("pap-online", "dqn", format!("PaP-online ends above {dqn}")),
                ("pap-offline", "pap-online", "PaP-offline ends above PaP-online".to_string()),
            ] {
                push(
                    "many objects",
                    format!("{label} ({walls})"),
                    format!("final 500 episodes' mean, {a} − {b}, paired"),
                    ordering(a, b, "paired_difference"),
                    Side::Above,
                );
            }
        }
        "transfer" | "transfer-arc" | "transfer-new-scene" => {
            let changes = summary.get("changes").and_then(Value::as_array).cloned().unwrap_or_default();
            for (i, c) in changes.iter().enumerate() {
                let after = c.get("after").and_then(Value::as_u64).unwrap_or(0);
                let k = index_where(c.get("comparisons"), |x| {
                    is(x, "better", "pap-online") && is(x, "worse", "pap-fresh") && is(x, "what", "first 500")
                });
                let claim = if name == "transfer-new-scene" {
                    "objects that inherit what their class learned in another scene start better".to_string()
                } else {
                    format!("a newcomer that inherits its class's models starts better (join at {after})")
                };
                push(
                    "transfer",
                    claim,
                    "first 500 episodes after the join, inheriting − fresh (pap-online − pap-fresh), paired".into(),
                    k.map(|k| format!("/changes/{i}/comparisons/{k}/paired_difference")),
                    Side::Above,
                );
            }
            // Beyond the paper, which claims only the head start: whether it lasts.
            push(
                "transfer",
                "beyond the paper: the inheriting world still ends above the fresh one".into(),
                "final 500 episodes' mean, pap-online − pap-fresh, paired".into(),
                ordering("pap-online", "pap-fresh", "paired_difference"),
                Side::Above,
            );
        }
        _ => {}
    }
    out
}

/// The summaries of the built-in presets found in `dir`, in the presets' order: each as
/// `dir/<preset>.summary.json` (how `docs/results/` holds them) or `dir/<preset>/summary.json`
/// (how `paprl experiment all --out dir` writes them). Presets with neither are left out.
pub fn load_dir(dir: &Path) -> Result<Vec<Value>, crate::LabError> {
    let mut out = Vec::new();
    for (name, _) in BUILTIN {
        let flat = dir.join(format!("{name}.summary.json"));
        let nested = dir.join(name).join("summary.json");
        let Some(path) = [flat, nested].into_iter().find(|p| p.exists()) else { continue };
        let context = format!("reading {}", path.display());
        let text = std::fs::read_to_string(&path).map_err(crate::LabError::io(context.clone()))?;
        let v = serde_json::from_str(&text).map_err(|e| crate::LabError::Io {
            context,
            source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
        })?;
        out.push(v);
    }
    Ok(out)
}

/// The prefix of the many-objects presets' names; the number of walls follows it.
const MANY: &str = "many-objects-";

/// The fewest and the most objects of the many-objects presets, whose leads are compared.
const MANY_FEWEST: u64 = 1;
const MANY_MOST: u64 = 8;

/// One method's final-window mean per seed, in the seeds' order.
fn final_per_seed(summary: &Value, method: &str) -> Option<Vec<f64>> {
    let m = v_methods(summary).into_iter().find(|x| is(x, "method", method))?;
    m.get("final_mean_per_seed")?.as_array()?.iter().map(Value::as_f64).collect()
}

/// The claim that PaP's lead over MO-DQN grows with the number of objects: per seed, the lead
/// (PaP − MO-DQN, final window) in the world of the most objects against the lead in the world
/// of the fewest. The two worlds are other scenes, so their seeds share nothing: the interval
/// resamples the two presets' seeds apart.
fn many_objects(summaries: &[Value]) -> Vec<Claim> {
    let find = |n: u64| {
        summaries.iter().find(|v| v.pointer("/preset/name").and_then(Value::as_str) == Some(&format!("{MANY}{n}")))
    };
    let (Some(few), Some(most)) = (find(MANY_FEWEST), find(MANY_MOST)) else { return Vec::new() };
    let lead = |v: &Value, m: &str| -> Option<Vec<f64>> {
        let (x, y) = (final_per_seed(v, m)?, final_per_seed(v, "dqn")?);
        (x.len() == y.len()).then(|| x.iter().zip(&y).map(|(a, b)| a - b).collect())
    };
    let mut out = Vec::new();
    for (m, label) in [("pap-offline", "PaP-offline"), ("pap-online", "PaP-online")] {
        let (Some(a), Some(b)) = (lead(most, m), lead(few, m)) else { continue };
        let estimate = crate::stats::difference_of_means(&a, &b, 11);
        out.push(Claim {
            figure: "many objects",
            claim: format!("{label}'s lead over MO-DQN grows with the number of objects"),
            preset: format!("{MANY}{MANY_FEWEST}, {MANY}{MANY_MOST}"),
            statistic: format!(
                "lead ({m} − dqn, final 500 episodes' mean, per seed) with {MANY_MOST} walls − with {MANY_FEWEST}, seeds resampled per preset"
            ),
            pointer: format!("/methods/*/final_mean_per_seed of {MANY}{MANY_FEWEST} and {MANY}{MANY_MOST}"),
            side: Side::Above,
            verdict: Verdict::of(&estimate, Side::Above),
            estimate,
        });
    }
    out
}

/// Every claim of every summary, in the summaries' order, then the claims read across presets.
pub fn of_summaries(summaries: &[Value]) -> Vec<Claim> {
    let mut out: Vec<Claim> = summaries.iter().flat_map(of_summary).collect();
    out.extend(many_objects(summaries));
    out
}

/// The claims as a Markdown table, the rule and the untested claims after it.
pub fn markdown(claims: &[Claim]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| paper | claim | preset | statistic | value [95 % CI] | verdict |");
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- |");
    for c in claims {
        let e = &c.estimate;
        let value = if c.statistic.starts_with("episodes") {
            format!("{:+.0} [{:+.0}, {:+.0}]", e.value, e.lo, e.hi)
        } else {
            format!("{:+.3} [{:+.3}, {:+.3}]", e.value, e.lo, e.hi)
        };
        let _ = writeln!(
            s,
            "| {} | {} | `{}` | {} | {value} | {} |",
            c.figure,
            c.claim,
            c.preset,
            c.statistic,
            c.verdict.word()
        );
    }
    let count = |v| claims.iter().filter(|c| c.verdict == v).count();
    let _ = writeln!(
        s,
        "\n{} held, {} not held, {} inconclusive. The rule — {RULE}. Intervals are percentile \
         bootstraps over the world seeds; a difference between two methods is taken per seed \
         (both methods play the same world seeds), and its interval resamples the seeds; a lead \
         compared across two many-objects presets (other worlds, whose seeds share nothing) \
         resamples each preset's seeds apart.",
        count(Verdict::Held),
        count(Verdict::NotHeld),
        count(Verdict::Inconclusive)
    );
    let _ = writeln!(s, "\nNot tested here:\n");
    for u in UNTESTED {
        let _ = writeln!(s, "- {u}");
    }
    s
}

/// The mean of `f` over the values of the object at `pointer` (a map of seed → reference).
fn mean_over(summary: &Value, pointer: &str, f: impl Fn(&Value) -> Option<f64>) -> Option<f64> {
    let values: Vec<f64> = summary.pointer(pointer)?.as_object()?.values().filter_map(f).collect();
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Each preset's final level: the references and every method's mean reward over the final
/// window, normalised `(x − random) / (oracle − random)` in brackets.
pub fn levels(summaries: &[Value]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| preset | seeds × episodes | oracle | random | best constant | pap-offline | pap-online | pap-fresh | (MO-)DQN |"
    );
    let _ = writeln!(s, "| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for v in summaries {
        let name = v.pointer("/preset/name").and_then(Value::as_str).unwrap_or_default();
        let n = |p: &str| v.pointer(p).and_then(Value::as_u64).unwrap_or(0);
        let oracle = mean_over(v, "/references", |r| r.get("oracle_mean")?.as_f64());
        let random = mean_over(v, "/references", |r| r.get("random_mean")?.as_f64());
        let norm = |x: f64| match (oracle, random) {
            (Some(o), Some(r)) if o > r => format!(" ({:.2})", (x - r) / (o - r)),
            _ => String::new(),
        };
        let cell = |x: Option<f64>| x.map_or("—".to_string(), |x| format!("{x:.3}"));
        let constant = mean_over(v, "/constant/per_seed", |r| r.get(0)?.as_f64());
        let method = |m: &str| {
            v.get("methods")
                .and_then(Value::as_array)
                .and_then(|ms| ms.iter().find(|x| is(x, "method", m)))
                .and_then(|x| x.pointer("/final_mean/value")?.as_f64())
                .map_or("—".to_string(), |x| format!("{x:.3}{}", norm(x)))
        };
        let _ = writeln!(
            s,
            "| `{name}` | {} × {} | {} | {} | {}{} | {} | {} | {} | {} |",
            n("/preset/seeds"),
            n("/preset/episodes"),
            cell(oracle),
            cell(random),
            cell(constant),
            constant.map_or(String::new(), norm),
            method("pap-offline"),
            method("pap-online"),
            method("pap-fresh"),
            method("dqn"),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule at its edges: an interval wholly above, wholly below, or across zero.
    #[test]
    fn the_verdict_follows_the_interval_not_the_point() {
        let e = |value, lo, hi| Estimate { value, lo, hi };
        assert_eq!(Verdict::of(&e(0.1, 0.01, 0.2), Side::Above), Verdict::Held);
        assert_eq!(Verdict::of(&e(0.1, -0.01, 0.2), Side::Above), Verdict::Inconclusive);
        assert_eq!(Verdict::of(&e(-0.1, -0.2, -0.01), Side::Above), Verdict::NotHeld);
        assert_eq!(Verdict::of(&e(-50.0, -80.0, -10.0), Side::Below), Verdict::Held);
        assert_eq!(Verdict::of(&e(50.0, 10.0, 80.0), Side::Below), Verdict::NotHeld);
    }

    /// A summary's claims point at the statistics they quote.
    #[test]
    fn claims_quote_the_summary_they_point_into() {
        let summary = serde_json::json!({
            "preset": { "name": "fig3-single-rotating" },
            "orderings": [
                { "better": "pap-offline", "worse": "pap-online",
                  "paired_difference": { "value": 0.0, "lo": -0.01, "hi": 0.01 },
                  "paired_episodes_to_80pct": { "value": -200.0, "lo": -300.0, "hi": -100.0 } },
                { "better": "pap-offline", "worse": "dqn",
                  "paired_difference": { "value": 0.02, "lo": 0.01, "hi": 0.03 } },
                { "better": "pap-online", "worse": "dqn",
                  "paired_difference": { "value": -0.02, "lo": -0.03, "hi": -0.01 },
                  "paired_episodes_to_80pct": { "value": -500.0, "lo": -700.0, "hi": 100.0 } },
            ],
        });
        let claims = of_summary(&summary);
        let verdicts: Vec<(String, Verdict)> = claims.iter().map(|c| (c.claim.clone(), c.verdict)).collect();
        assert_eq!(
            verdicts,
            vec![
                ("PaP-offline ends above DQN".to_string(), Verdict::Held),
                ("PaP-online ends above DQN".to_string(), Verdict::NotHeld),
                ("PaP-offline is more sample-efficient than PaP-online".to_string(), Verdict::Held),
                ("DQN improves more slowly than PaP".to_string(), Verdict::Inconclusive),
            ]
        );
        for c in &claims {
            assert_eq!(estimate_at(&summary, &c.pointer), Some(c.estimate));
        }
        let md = markdown(&claims);
        assert!(md.contains("| Fig. 3 | PaP-online ends above DQN | `fig3-single-rotating` |"), "{md}");
        assert!(md.contains("2 held, 1 not held, 1 inconclusive"), "{md}");
    }

    /// The many-objects presets give per-N claims from their orderings and, read together, the
    /// claim that the lead grows: the lead with 8 walls minus the lead with 1, which holds when
    /// it grew on every seed and does not when it shrank.
    #[test]
    fn the_many_objects_lead_is_compared_across_presets() {
        let many = |n: u64, lead: f64| {
            let dqn: Vec<f64> = (0..10).map(|s| 0.2 + 0.01 * s as f64).collect();
            let pap: Vec<f64> = dqn.iter().enumerate().map(|(s, d)| d + lead + 0.002 * s as f64).collect();
            serde_json::json!({
                "preset": { "name": format!("many-objects-{n}") },
                "methods": [
                    { "method": "pap-offline", "final_mean_per_seed": pap },
                    { "method": "pap-online", "final_mean_per_seed": pap },
                    { "method": "dqn", "final_mean_per_seed": dqn },
                ],
                "orderings": [
                    { "better": "pap-offline", "worse": "dqn",
                      "paired_difference": { "value": lead, "lo": lead - 0.01, "hi": lead + 0.01 } },
                ],
            })
        };
        let grows = of_summaries(&[many(1, 0.0), many(8, 0.05)]);
        let row = |c: &[Claim], claim: &str| c.iter().find(|x| x.claim == claim).map(|x| (x.verdict, x.estimate.value));
        assert_eq!(row(&grows, "PaP-offline ends above DQN (1 wall)").map(|r| r.0), Some(Verdict::Inconclusive));
        assert_eq!(row(&grows, "PaP-offline ends above MO-DQN (8 walls)").map(|r| r.0), Some(Verdict::Held));
        let (v, value) = row(&grows, "PaP-offline's lead over MO-DQN grows with the number of objects").unwrap();
        assert_eq!(v, Verdict::Held);
        assert!((value - 0.05).abs() < 1e-9, "{value}");
        let shrinks = of_summaries(&[many(1, 0.05), many(8, 0.0)]);
        let (v, _) = row(&shrinks, "PaP-online's lead over MO-DQN grows with the number of objects").unwrap();
        assert_eq!(v, Verdict::NotHeld);
        // Without both ends of the sweep there is nothing to compare.
        assert!(
            row(&of_summaries(&[many(8, 0.05)]), "PaP-offline's lead over MO-DQN grows with the number of objects")
                .is_none()
        );
    }

    /// The report's claims table is the one the committed summaries give: regenerate it with
    /// `paprl claims docs/results` when a summary changes, and this test says where it differs.
    #[test]
    fn the_committed_report_leads_with_the_claims_of_the_committed_summaries() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs");
        let summaries = load_dir(&docs.join("results")).unwrap();
        assert_eq!(summaries.len(), BUILTIN.len(), "docs/results holds a summary of every built-in preset");
        let table = markdown(&of_summaries(&summaries));
        let report = std::fs::read_to_string(docs.join("results.md")).unwrap();
        for line in levels(&summaries).lines() {
            assert!(
                report.contains(line),
                "docs/results.md lacks this line of the levels table of `paprl claims`:\n{line}"
            );
        }
        let Some(at) = report.find(&table) else {
            let missing: Vec<&str> = table.lines().filter(|l| !report.contains(l)).collect();
            panic!("docs/results.md lacks these lines of `paprl claims docs/results`:\n{}", missing.join("\n"));
        };
        let first_section = report.find("\n## ").unwrap_or(report.len());
        let second_section = report[first_section + 1..].find("\n## ").map_or(report.len(), |i| i + first_section + 1);
        assert!(at < second_section, "the claims table is not in docs/results.md's first section");
    }
}
