//! The trust factor: which reward model an object relies on, its own `o.Q` or its class's
//! `c.Q`. After every episode the absolute error `|r − Q(p(s, a), a)|` of both models is
//! recorded; over the last K episodes `TF = 1 / (1 + Σ errors)` of the model in use, and when
//! the window is full and `TF ≤ h` the object switches to the other model and both windows
//! restart (the paper's rule). No switch happens before K episodes.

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

/// What a checkpoint keeps of the trust factor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrustState {
    pub in_use: InUse,
    pub window: Vec<f64>,
    #[serde(default)]
    pub other_window: Vec<f64>,
    pub switches: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Trust {
    /// K.
    window_len: usize,
    /// h.
    threshold: f64,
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
    pub fn new(window_len: usize, threshold: f64, in_use: InUse) -> Self {
        Trust { window_len, threshold, in_use, window: VecDeque::new(), other: VecDeque::new(), switches: 0 }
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
        if self.window.len() >= self.window_len && self.trust_factor() <= self.threshold {
            let from = self.in_use;
            self.in_use = from.other();
            self.switches += 1;
            self.window.clear();
            self.other.clear();
            return Some((from, self.in_use));
        }
        None
    }

    pub fn state(&self) -> TrustState {
        TrustState {
            in_use: self.in_use,
            window: self.window.iter().copied().collect(),
            other_window: self.other.iter().copied().collect(),
            switches: self.switches,
        }
    }

    pub fn restore(&mut self, s: &TrustState) {
        self.in_use = s.in_use;
        self.window = s.window.iter().copied().collect();
        self.other = s.other_window.iter().copied().collect();
        self.switches = s.switches;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switches_only_with_a_full_window_at_or_below_the_threshold() {
        // Threshold 1: any error at all switches, but never before K episodes.
        let mut t = Trust::new(5, 1.0, InUse::Own);
        for _ in 0..4 {
            assert_eq!(t.record(0.1, 0.0), None, "switched before the trust window was full");
        }
        assert_eq!(t.record(0.1, 0.0), Some((InUse::Own, InUse::Class)));
        assert_eq!((t.switches(), t.in_use()), (1, InUse::Class));
        assert!(!t.has_evidence(), "the windows restart after a switch");
        // Threshold 0: never switches.
        let mut t = Trust::new(5, 0.0, InUse::Own);
        for _ in 0..30 {
            assert_eq!(t.record(1.0, 1.0), None);
        }
        assert!((t.trust_factor() - 1.0 / 6.0).abs() < 1e-12, "TF = 1 / (1 + Σ over the last K)");
    }

    #[test]
    fn state_round_trips() {
        let mut t = Trust::new(3, 0.1, InUse::Class);
        t.record(0.2, 0.4);
        let mut u = Trust::new(3, 0.1, InUse::Own);
        u.restore(&t.state());
        assert_eq!(u, t);
        assert_eq!(u.trust_factors(), (1.0 / 1.4, 1.0 / 1.2));
    }
}
