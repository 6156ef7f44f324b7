//! Model fits: the transition, reward, composed and DQN models fitted offline to random-action
//! episodes of the scene and scored per output on held-out interactions.

use paprl_agent::model::{Arch, Mlp, Scratch};
use paprl_agent::pretrain::train_offline;
use paprl_core::features::{ACTION_DIM, POST_STATE_DIM, POST_STATE_NAMES, STATE_DIM};
use paprl_core::{ClassName, seed};
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode;
use paprl_env::template::Template;
use serde::{Deserialize, Serialize};

use super::parallel::par_map;
use crate::error::LabError;

/// One model's held-out fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    /// The object (index into the final slots) and its class.
    pub object: usize,
    pub class: ClassName,
    /// What was fitted, e.g. `p(s, a) → s'`.
    pub model: String,
    /// Where the data came from.
    pub data: String,
    pub train_rows: usize,
    pub held_out_rows: usize,
    /// Held-out mean squared error per output in target-standard-deviation units (1.0 = no better
    /// than predicting the mean; 0 = exact), with the outputs' names.
    pub per_output: Vec<(String, f64)>,
}

/// One object's interactions from random-action episodes of the scene, aligned row for row.
#[derive(Default)]
struct Interactions {
    pre_action: Vec<f32>,
    post_action: Vec<f32>,
    post: Vec<f32>,
    reward: Vec<f32>,
}

impl Interactions {
    fn len(&self) -> usize {
        self.reward.len()
    }
}

/// Random-action episodes of the scene: per object, every interaction where it acted.
fn scene_rows(template: &Template, seed_value: u64, episodes: u64, threads: usize) -> Vec<Interactions> {
    let per = par_map(0..episodes, threads, &|e, pipeline| {
        let draw = BallDraw::for_episode(&template.scene, seed_value, e);
        let mut rng = seed::rng(seed_value, seed::stream::PROBE, e);
        let o = run_episode(template, &draw, pipeline, |k, _| {
            Some(template.objects[k].class.action_box().sample(&mut rng))
        });
        (o.reward, o.interactions)
    });
    let mut rows: Vec<Interactions> = (0..template.objects.len()).map(|_| Interactions::default()).collect();
    for (reward, interactions) in per {
        for (k, it) in interactions.iter().enumerate() {
            if let (Some(pre), Some(post), Some(a)) = (it.pre_state, it.post_state, &it.action) {
                let r = &mut rows[k];
                r.pre_action.extend(pre.iter().chain(a).map(|&v| v as f32));
                r.post_action.extend(post.iter().chain(a).map(|&v| v as f32));
                r.post.extend(post.iter().map(|&v| v as f32));
                r.reward.push(reward as f32);
            }
        }
    }
    rows
}

/// Held-out error per output with the target's own spread as the unit.
fn per_output_in_target_units(predicted: &[f32], target: &[f32], dim: usize) -> Vec<f64> {
    let n = (target.len() / dim).max(1) as f64;
    (0..dim)
        .map(|j| {
            let t: Vec<f64> = target.iter().skip(j).step_by(dim).map(|&v| f64::from(v)).collect();
            let mean = t.iter().sum::<f64>() / n;
            let var = t.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            let se =
                predicted.iter().skip(j).step_by(dim).zip(&t).map(|(&p, v)| (f64::from(p) - v).powi(2)).sum::<f64>()
                    / n;
            se / var.max(1e-12)
        })
        .collect()
}

/// Raw outputs of `m` on raw rows (copied: prediction normalises in place).
fn predict(m: &Mlp, rows: &[f32]) -> Vec<f32> {
    let mut out = Vec::new();
    m.predict(&mut rows.to_vec(), &mut out, &mut Scratch::default());
    out
}

fn named(names: &[&str], values: Vec<f64>) -> Vec<(String, f64)> {
    names.iter().map(|n| n.to_string()).zip(values).collect()
}

/// The fits of every object's models on `episodes` random-action episodes of `seed_value`
/// (90 % train, the last 10 % held out); `pretrained` scores a class's simulator-trained
/// transition model on all of the object's in-scene rows.
pub fn fits(
    template: &Template,
    seed_value: u64,
    episodes: u64,
    hidden: usize,
    epochs: usize,
    threads: usize,
    pretrained: &dyn Fn(ClassName) -> Option<Mlp>,
) -> Result<Vec<Fit>, LabError> {
    let data = "scene, random actions".to_string();
    let mut out = Vec::new();
    for (k, rows) in scene_rows(template, seed_value, episodes, threads).into_iter().enumerate() {
        let class = template.objects[k].class;
        let n = rows.len();
        if n < 100 {
            continue;
        }
        let split = n * 9 / 10;
        let fit = |model: &str, data: &str, per_output: Vec<(String, f64)>| Fit {
            object: k,
            class,
            model: model.into(),
            data: data.into(),
            train_rows: split,
            held_out_rows: n - split,
            per_output,
        };
        let din = STATE_DIM + ACTION_DIM;
        let qin = POST_STATE_DIM + ACTION_DIM;
        // Fitted on the first 90 % of the rows (train_offline's split), scored on the rest.
        let train = |x: &[f32], y: &[f32], input: usize, output: usize| {
            train_offline(x, y, Arch { input, hidden, output }, epochs, seed_value, || {}).map(|(m, _)| m)
        };
        let held = |v: &[f32], dim: usize| v[split * dim..].to_vec();
        let r_held = held(&rows.reward, 1);
        let reward_fit = |model: &str, predicted: &[f32]| {
            fit(model, &data, named(&["r"], per_output_in_target_units(predicted, &r_held, 1)))
        };
        let p = train(&rows.pre_action, &rows.post, din, POST_STATE_DIM)?;
        let predicted_post = predict(&p, &held(&rows.pre_action, din));
        out.push(fit(
            "p(s, a) → s'",
            &data,
            named(
                &POST_STATE_NAMES,
                per_output_in_target_units(&predicted_post, &held(&rows.post, POST_STATE_DIM), POST_STATE_DIM),
            ),
        ));
        let q = train(&rows.post_action, &rows.reward, qin, 1)?;
        out.push(reward_fit("Q(s', a) → r, true s'", &predict(&q, &held(&rows.post_action, qin))));
        // The composition the argmax uses: the reward model on the transition model's s'.
        let mut composed_in: Vec<f32> = Vec::with_capacity((n - split) * qin);
        for (s, a) in predicted_post.chunks_exact(POST_STATE_DIM).zip(held(&rows.pre_action, din).chunks_exact(din)) {
            composed_in.extend_from_slice(s);
            composed_in.extend_from_slice(&a[STATE_DIM..]);
        }
        out.push(reward_fit("Q(p(s, a), a) → r", &predict(&q, &composed_in)));
        let dqn = train(&rows.pre_action, &rows.reward, din, 1)?;
        out.push(reward_fit("Q(s, a) → r (DQN)", &predict(&dqn, &held(&rows.pre_action, din))));
        if let Some(m) = pretrained(class) {
            let all = predict(&m, &rows.pre_action);
            let mut f = fit(
                "p(s, a) → s', pre-trained in the simulator",
                "scene, random actions (all rows held out)",
                named(&POST_STATE_NAMES, per_output_in_target_units(&all, &rows.post, POST_STATE_DIM)),
            );
            f.train_rows = 0;
            f.held_out_rows = n;
            out.push(f);
        }
    }
    Ok(out)
}
