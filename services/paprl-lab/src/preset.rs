//! Experiment presets: an experiment is data — a scene, the methods to compare, episodes and
//! seeds, which slots start filled and when objects join or leave — in a small TOML file, so a
//! new experiment needs no Rust. The paper's set-ups ship in the repository's `presets/` folder
//! and are compiled in; `--preset-file` loads any other.

use std::collections::BTreeMap;

use paprl_agent::{LearnConfig, Method};
use paprl_core::ClassName;
use serde::{Deserialize, Serialize};

use crate::error::LabError;

/// How an experiment runs one object's agent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum ExpMethod {
    /// The paper's method with the class transition model pre-trained in the reward-free
    /// simulator before episode 0 (that cost is reported apart, never counted as episodes).
    PapOffline,
    /// The paper's method learning its transition model at run time.
    PapOnline,
    /// `pap-online` whose newcomers start from fresh models instead of inheriting (transfer).
    PapFresh,
    /// PHYRE's DQN, one per object (MO-DQN with several).
    Dqn,
    /// Uniform-random actions (the reference line).
    Random,
}

impl ExpMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            ExpMethod::PapOffline => "pap-offline",
            ExpMethod::PapOnline => "pap-online",
            ExpMethod::PapFresh => "pap-fresh",
            ExpMethod::Dqn => "dqn",
            ExpMethod::Random => "random",
        }
    }

    /// The agent method behind it.
    pub fn agent_method(self) -> Method {
        match self {
            ExpMethod::PapOffline | ExpMethod::PapOnline | ExpMethod::PapFresh => Method::Pap,
            ExpMethod::Dqn => Method::Dqn,
            ExpMethod::Random => Method::Random,
        }
    }

    /// Whether newcomers inherit their class's latest models (as `paprl-agent --registry`).
    pub fn inherits(self) -> bool {
        matches!(self, ExpMethod::PapOffline | ExpMethod::PapOnline)
    }
}

impl std::str::FromStr for ExpMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "pap-offline" => Ok(ExpMethod::PapOffline),
            "pap-online" => Ok(ExpMethod::PapOnline),
            "pap-fresh" => Ok(ExpMethod::PapFresh),
            "dqn" => Ok(ExpMethod::Dqn),
            "random" => Ok(ExpMethod::Random),
            other => {
                Err(format!("unknown method {other:?}; expected pap-offline, pap-online, pap-fresh, dqn or random"))
            }
        }
    }
}

impl std::fmt::Display for ExpMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // `pad`, not `write_str`, so that a width such as `{:<12}` in a table applies.
        f.pad(self.as_str())
    }
}

/// A membership change after an episode: slots whose objects join or leave.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Change {
    /// Takes effect after this many episodes (at that boundary).
    pub after: u64,
    #[serde(default)]
    pub join: Vec<usize>,
    #[serde(default)]
    pub leave: Vec<usize>,
}

/// Transfer into a new environment: before episode 0, a world of another scene runs the
/// preset's method for `episodes` episodes (every slot filled, the same world seed) and its
/// objects publish to the class store; the preset's objects then start from what their classes
/// learned there (`pap-fresh`'s start from nothing).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    /// A built-in scene or a TOML file.
    pub scene: String,
    pub episodes: u64,
}

fn default_seeds() -> u64 {
    5
}
fn default_last() -> u64 {
    500
}
fn default_oracle_budget() -> usize {
    150
}
fn default_publish() -> u64 {
    100
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// A built-in scene or a TOML file.
    pub scene: String,
    pub episodes: u64,
    /// How many world seeds: `first_seed..first_seed + seeds` (the reported seeds start at 0;
    /// tuning runs use seeds from 100 on, see docs/results.md).
    #[serde(default = "default_seeds")]
    pub seeds: u64,
    #[serde(default)]
    pub first_seed: u64,
    pub methods: Vec<ExpMethod>,
    /// The final window the statistics average over.
    #[serde(default = "default_last")]
    pub last: u64,
    /// Oracle search budget per episode (0: no oracle reference).
    #[serde(default = "default_oracle_budget")]
    pub oracle_budget: usize,
    /// Slots filled at episode 0 (default: every slot).
    #[serde(default)]
    pub initial: Option<Vec<usize>>,
    #[serde(default)]
    pub schedule: Vec<Change>,
    /// Where the class models the objects start from were learned, when not in this world.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inherit_from: Option<Source>,
    /// Objects publish their models every this many episodes once they learned from as many.
    #[serde(default = "default_publish")]
    pub publish_every: u64,
    /// Hyperparameters of every learning agent (the same for every method).
    #[serde(default)]
    pub learn: LearnConfig,
    /// The size (wall length or arc radius, metres) each class's transition model is pre-trained
    /// at for PaP-offline, where it is not the class's default (wall 5 m, arc 2 m): a scene
    /// whose objects are of another size wants its class model simulated at that size.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub pretrain_size: BTreeMap<ClassName, f64>,
}

/// The presets that ship with PaPRL (`presets/*.toml`).
pub const BUILTIN: [(&str, &str); 14] = [
    ("fig3-single-rotating", include_str!("../../../presets/fig3-single-rotating.toml")),
    ("fig3-single-arc", include_str!("../../../presets/fig3-single-arc.toml")),
    ("fig3-two-rotating", include_str!("../../../presets/fig3-two-rotating.toml")),
    ("fig3-two-arc", include_str!("../../../presets/fig3-two-arc.toml")),
    ("mixed", include_str!("../../../presets/mixed.toml")),
    ("fig4-add-remove", include_str!("../../../presets/fig4-add-remove.toml")),
    ("transfer", include_str!("../../../presets/transfer.toml")),
    ("transfer-arc", include_str!("../../../presets/transfer-arc.toml")),
    ("transfer-new-scene", include_str!("../../../presets/transfer-new-scene.toml")),
    ("fig3-wide-arc", include_str!("../../../presets/fig3-wide-arc.toml")),
    ("many-objects-1", include_str!("../../../presets/many-objects-1.toml")),
    ("many-objects-2", include_str!("../../../presets/many-objects-2.toml")),
    ("many-objects-4", include_str!("../../../presets/many-objects-4.toml")),
    ("many-objects-8", include_str!("../../../presets/many-objects-8.toml")),
];

impl Preset {
    pub fn from_toml(text: &str, origin: &str) -> Result<Preset, LabError> {
        let p: Preset = toml::from_str(text).map_err(|e| LabError::Preset(format!("{origin}: {e}")))?;
        p.validate().map_err(|e| LabError::Preset(format!("{origin}: {e}")))?;
        Ok(p)
    }

    /// A built-in preset by name.
    pub fn builtin(name: &str) -> Result<Preset, LabError> {
        let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name) else {
            let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
            return Err(LabError::Preset(format!(
                "unknown experiment {name:?}; presets: {}, or `all` (or --preset-file FILE)",
                names.join(", ")
            )));
        };
        Preset::from_toml(text, &format!("presets/{name}.toml"))
    }

    pub fn load_file(path: &std::path::Path) -> Result<Preset, LabError> {
        let text = std::fs::read_to_string(path).map_err(LabError::io(format!("reading {}", path.display())))?;
        Preset::from_toml(&text, &path.display().to_string())
    }

    /// Checks the preset's own numbers; the caller names the file.
    fn validate(&self) -> Result<(), LabError> {
        let bad = |m: String| LabError::Preset(m);
        if self.episodes == 0 {
            return Err(bad("episodes must be at least 1".into()));
        }
        if self.seeds == 0 {
            return Err(bad("seeds must be at least 1".into()));
        }
        if self.methods.is_empty() {
            return Err(bad("methods must name at least one method".into()));
        }
        if let Some(src) = &self.inherit_from {
            if src.episodes == 0 {
                return Err(bad("[inherit_from] episodes must be at least 1".into()));
            }
            paprl_env::scene::SceneSpec::load(&src.scene).map_err(|e| bad(format!("[inherit_from] scene: {e}")))?;
        }
        self.learn.validate().map_err(|e| bad(format!("[learn]: {e}")))?;
        for (&class, &size) in &self.pretrain_size {
            // The simulator's world is the one pre-training builds: refuse here, at load, what
            // it would refuse after the runs started.
            paprl_env::simulator::solo_scene(class, size)
                .validate()
                .map_err(|e| bad(format!("[pretrain_size] {class} = {size}: {e}")))?;
        }
        let mut last = 0;
        for c in &self.schedule {
            if c.after == 0 || c.after >= self.episodes || c.after < last {
                return Err(bad(format!(
                    "schedule: after = {} must be in 1..{} and in ascending order",
                    c.after, self.episodes
                )));
            }
            last = c.after;
        }
        Ok(())
    }

    /// The world seeds of the runs.
    pub fn seed_list(&self) -> Vec<u64> {
        (self.first_seed..self.first_seed + self.seeds).collect()
    }

    /// The slots filled at episode 0 for a scene of `slots` slots.
    pub fn initial_slots(&self, slots: usize) -> Vec<usize> {
        self.initial.clone().unwrap_or_else(|| (0..slots).collect())
    }

    /// Checks the slots named against the scene and the schedule's consistency (a slot joins
    /// only when empty, leaves only when filled).
    pub fn check_against(&self, slots: usize) -> Result<(), LabError> {
        let err = |m: String| Err(LabError::Preset(format!("{}: {m}", self.name)));
        let mut filled = vec![false; slots];
        for s in self.initial_slots(slots) {
            if s >= slots {
                return err(format!("initial slot {s} does not exist (the scene has {slots})"));
            }
            filled[s] = true;
        }
        for c in &self.schedule {
            for &s in &c.leave {
                if s >= slots || !filled[s] {
                    return err(format!("after {}: slot {s} leaves but is not filled", c.after));
                }
                filled[s] = false;
            }
            for &s in &c.join {
                if s >= slots || filled[s] {
                    return err(format!("after {}: slot {s} joins but is taken or does not exist", c.after));
                }
                filled[s] = true;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_preset_parses_and_fits_its_scene() {
        for (name, _) in BUILTIN {
            let p = Preset::builtin(name).unwrap();
            assert_eq!(p.name, name);
            let scene = paprl_env::scene::SceneSpec::load(&p.scene).unwrap();
            p.check_against(scene.slots.len()).unwrap();
        }
        assert!(Preset::builtin("fig9").unwrap_err().to_string().contains("fig3-single-rotating"));
    }

    /// The experiment's table lines its rows up with `{:<12}` on the method.
    #[test]
    fn method_names_pad_to_a_width() {
        assert_eq!(format!("{:<12}|", ExpMethod::Dqn), "dqn         |");
        assert_eq!(format!("{:>12}|", ExpMethod::PapOnline), "  pap-online|");
        assert_eq!(ExpMethod::PapOffline.to_string(), "pap-offline");
    }

    #[test]
    fn bad_presets_name_the_field() {
        let bad = "name = 'x'\nscene = 'mixed'\nepisodes = 10\nmethods = ['pap']\n";
        assert!(Preset::from_toml(bad, "x.toml").unwrap_err().to_string().contains("unknown variant"));
        let bad =
            "name = 'x'\nscene = 'mixed'\nepisodes = 10\nmethods = ['dqn']\n[[schedule]]\nafter = 20\njoin = [1]\n";
        assert!(Preset::from_toml(bad, "x.toml").unwrap_err().to_string().contains("after = 20"));
        let p = Preset::from_toml(
            "name = 'x'\nscene = 'mixed'\nepisodes = 10\nmethods = ['dqn']\n[[schedule]]\nafter = 5\njoin = [1]\n",
            "x",
        )
        .unwrap();
        assert!(p.check_against(3).unwrap_err().to_string().contains("slot 1 joins but is taken"));
    }

    /// `[pretrain_size]` names a class and a size the simulator can build; anything else is
    /// refused at load with the class, the size and why.
    #[test]
    fn pretrain_sizes_are_checked_at_load() {
        let wide = Preset::builtin("fig3-wide-arc").unwrap();
        assert_eq!(wide.pretrain_size.get(&ClassName::ArcWall), Some(&4.0));
        assert!(Preset::builtin("fig3-single-arc").unwrap().pretrain_size.is_empty());
        let base = "name = 'x'\nscene = 'single-arc'\nepisodes = 10\nmethods = ['pap-offline']\n[pretrain_size]\n";
        let e = Preset::from_toml(&format!("{base}arc-wall = -1.0\n"), "x.toml").unwrap_err().to_string();
        assert!(e.contains("[pretrain_size] arc-wall = -1") && e.contains("size"), "{e}");
        let e = Preset::from_toml(&format!("{base}arc-wall = 50.0\n"), "x.toml").unwrap_err().to_string();
        assert!(e.contains("arc-wall = 50"), "{e}");
        let e = Preset::from_toml(&format!("{base}ball = 1.0\n"), "x.toml").unwrap_err().to_string();
        assert!(e.contains("ball"), "{e}");
        let ok = Preset::from_toml(&format!("{base}rotating-wall = 3.0\n"), "x.toml").unwrap();
        assert_eq!(ok.pretrain_size.get(&ClassName::RotatingWall), Some(&3.0));
    }
}
