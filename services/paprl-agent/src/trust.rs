//! The trust factor: which reward model an object relies on, its own `o.Q` or its class's
//! `c.Q`. After every episode the absolute error `|r − Q(p(s, a), a)|` of both models is
//! recorded; over the last K episodes `TF = 1 / (1 + Σ errors)` of the model in use. No switch
//! happens before the window holds K episodes, and after a switch both windows restart.
//!
//! When to switch is a [`TrustRule`]. The paper's rule switches whenever `TF ≤ h`. The default,
//! `guarded`, departs from it in two ways, because on noisy rewards the literal rule keeps
//! switching to a model that is no better: a class model that was never trained (no registry or
//! file supplied one) is no alternative at all, and when `TF ≤ h` the object switches only if
//! the other model's trust factor over the same window is higher.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// The reward model an object uses to choose its action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InUse {
    Own,
    Class,
}

impl InUse {
    pub fn as_str(self) -> &'static str {
        match self {
            InUse::Own => "own",
            InUse::Class => "class",
        }
    }

    pub fn other(self) -> InUse {
        match self {
            InUse::Own => InUse::Class,
            InUse::Class => InUse::Own,
        }
    }
}

/// When an object switches between its own and its class's reward model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TrustRule {
    /// The paper's: switch whenever the model in use has `TF ≤ h`.
    Paper,
    /// Switch when `TF ≤ h` only to a model that exists (a class model that was inherited, or
    /// the own one) and whose trust factor over the same window is higher.
    #[default]
    Guarded,
}

/// What a checkpoint keeps of the trust factor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrustState {
    pub in_use: InUse,
    pub window: Vec<f64>,
    #[serde(default)]
    pub other_window: Vec<f64>,
    pub switches: u32,
    #[serde(default)]
    pub class_available: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Trust {
    /// K.
    window_len: usize,
    /// h.
    threshold: f64,
    rule: TrustRule,
    /// Whether a real class model exists (inherited from a registry or a file).
    class_available: bool,
    in_use: InUse,
    /// Errors of the model in use, the last K episodes.
    window: VecDeque<f64>,
    /// The same for the model not in use (publishing compares the two).
    other: VecDeque<f64>,
    switches: u32,
}

fn tf(w: &VecDeque<f64>) -> f64 {
    1.0 / (1.0 + w.iter().sum::<f64>())
}

impl Trust {
    pub fn new(window_len: usize, threshold: f64, rule: TrustRule, in_use: InUse) -> Self {
        Trust {
            window_len,
            threshold,
            rule,
            class_available: false,
            in_use,
            window: VecDeque::new(),
            other: VecDeque::new(),
            switches: 0,
        }
    }

    /// A real class model is there to switch to (it was inherited).
    pub fn class_arrived(&mut self) {
        self.class_available = true;
    }

    /// Whether a real class model exists (else `c.Q` is the fresh, untrained network).
    pub fn class_available(&self) -> bool {
        self.class_available
    }

    pub fn in_use(&self) -> InUse {
        self.in_use
    }

    /// Sets the model in use without counting a switch (an object that inherits before its
    /// first episode starts on its class's model).
    pub fn start_on(&mut self, m: InUse) {
        self.in_use = m;
    }

    pub fn switches(&self) -> u32 {
        self.switches
    }

    /// TF of the model in use.
    pub fn trust_factor(&self) -> f64 {
        tf(&self.window)
    }

    /// `(own, class)` trust factors over the current windows.
    pub fn trust_factors(&self) -> (f64, f64) {
        match self.in_use {
            InUse::Own => (tf(&self.window), tf(&self.other)),
            InUse::Class => (tf(&self.other), tf(&self.window)),
        }
    }

    /// Whether any episode was recorded since the last switch.
    pub fn has_evidence(&self) -> bool {
        !(self.window.is_empty() && self.other.is_empty())
    }

    /// Records one episode's errors (a non-finite error counts as 1, the largest a reward in
    /// [0, 1] allows); returns `(from, to)` when the object switches.
    pub fn record(&mut self, err_in_use: f64, err_other: f64) -> Option<(InUse, InUse)> {
        let clean = |e: f64| if e.is_finite() { e } else { 1.0 };
        for (w, e) in [(&mut self.window, err_in_use), (&mut self.other, err_other)] {
            w.push_back(clean(e));
            while w.len() > self.window_len {
                w.pop_front();
            }
        }
        if self.window.len() >= self.window_len && self.trust_factor() <= self.threshold && self.worth_switching() {
            let from = self.in_use;
            self.in_use = from.other();
            self.switches += 1;
            self.window.clear();
            self.other.clear();
            return Some((from, self.in_use));
        }
        None
    }

    fn worth_switching(&self) -> bool {
        match self.rule {
            TrustRule::Paper => true,
            TrustRule::Guarded => {
                let other_exists = self.in_use == InUse::Class || self.class_available;
                other_exists && tf(&self.other) > tf(&self.window)
            }
        }
    }

    pub fn state(&self) -> TrustState {
        TrustState {
            in_use: self.in_use,
            window: self.window.iter().copied().collect(),
            other_window: self.other.iter().copied().collect(),
            switches: self.switches,
            class_available: self.class_available,
        }
    }

    pub fn restore(&mut self, s: &TrustState) {
        self.in_use = s.in_use;
        self.window = s.window.iter().copied().collect();
        self.other = s.other_window.iter().copied().collect();
        self.switches = s.switches;
        self.class_available = s.class_available;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guarded_rule_never_switches_to_an_untrained_or_worse_model() {
        // No class model yet: however bad the own model, it stays.
        let mut t = Trust::new(3, 1.0, TrustRule::Guarded, InUse::Own);
        for _ in 0..10 {
            assert_eq!(t.record(0.9, 0.9), None);
        }
        // (A fresh c.Q can even look better by chance; it still is no alternative.)
        assert_eq!(t.record(0.9, 0.0), None);
        assert_eq!(t.record(0.9, 0.9), None);
        assert_eq!(t.record(0.9, 0.9), None);
        // A class model arrives, but it is worse over the window: still no switch.
        t.class_arrived();
        for _ in 0..10 {
            assert_eq!(t.record(0.5, 0.8), None);
        }
        // Now it does better: once its window's sum is lower (0.8 + 0.8 + 0.1 is not yet below
        // 1.5; 0.8 + 0.1 + 0.1 is), switch.
        assert_eq!(t.record(0.5, 0.1), None, "the other model's window is not yet better");
        assert_eq!(t.record(0.5, 0.1), Some((InUse::Own, InUse::Class)));
    }

    #[test]
    fn switches_only_with_a_full_window_at_or_below_the_threshold() {
        // Threshold 1: any error at all switches, but never before K episodes.
        let mut t = Trust::new(5, 1.0, TrustRule::Paper, InUse::Own);
        for _ in 0..4 {
            assert_eq!(t.record(0.1, 0.0), None, "switched before the trust window was full");
        }
        assert_eq!(t.record(0.1, 0.0), Some((InUse::Own, InUse::Class)));
        assert_eq!((t.switches(), t.in_use()), (1, InUse::Class));
        assert!(!t.has_evidence(), "the windows restart after a switch");
        // Threshold 0: never switches.
        let mut t = Trust::new(5, 0.0, TrustRule::Paper, InUse::Own);
        for _ in 0..30 {
            assert_eq!(t.record(1.0, 1.0), None);
        }
        assert!((t.trust_factor() - 1.0 / 6.0).abs() < 1e-12, "TF = 1 / (1 + Σ over the last K)");
    }

    #[test]
    fn state_round_trips() {
        let mut t = Trust::new(3, 0.1, TrustRule::Guarded, InUse::Class);
        t.class_arrived();
        t.record(0.2, 0.4);
        let mut u = Trust::new(3, 0.1, TrustRule::Guarded, InUse::Own);
        u.restore(&t.state());
        assert_eq!(u, t);
        assert_eq!(u.trust_factors(), (1.0 / 1.4, 1.0 / 1.2));
    }
}
