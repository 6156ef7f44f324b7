//! The learning agents: PaP learns on `single-rotating` by a margin chance cannot explain; a
//! checkpointed agent restarted from its state dir continues exactly where it stopped; bad
//! input leaves the models untouched.

use paprl_agent::agent::Agent;
use paprl_agent::learner::{Learner, Scoring};
use paprl_agent::policy::Policy;
use paprl_agent::{LearnConfig, Method};
use paprl_core::ClassName;
use paprl_lab::harness::{join_in_process, run_curve};
use paprl_proto::v1::{DecideRequest, EndEpisodeRequest};

fn small() -> LearnConfig {
    // Fewer candidates than the default 10,000 keep the test quick; the method is the same.
    LearnConfig { candidates: 2000, ..LearnConfig::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pap_learns_single_rotating_far_beyond_random() {
    let scene = paprl_env::scene::builtin("single-rotating").unwrap();
    let pap = run_curve(&scene, Method::Pap, 0, 800, &small(), |_| {}).await.unwrap();
    let random = run_curve(&scene, Method::Random, 0, 800, &small(), |_| {}).await.unwrap();
    let (p, r) = (pap.mean_last(200), random.mean_last(200));
    eprintln!("mean reward over episodes 600-799: pap {p:.3}, random {r:.3}");
    // Random's mean over 200 episodes has a standard error near 0.01; 0.2 is ~20 of them.
    assert!(p > r + 0.2, "pap {p:.3} vs random {r:.3}");
    assert!(
        pap.mean_last(200) > pap.rewards[..200].iter().sum::<f64>() / 200.0 + 0.1,
        "no improvement over the first 200 episodes"
    );
}

fn pre(e: u64) -> Vec<f64> {
    vec![(e as f64 * 0.37).sin() * 2.0, 2.5, 0.3, -6.0 - (e % 7) as f64 * 0.2, 0.4, -1.5, 0.6, 0.7, 12.0]
}

/// Drives an agent through episodes `range` with synthetic but consistent outcomes.
fn drive(agent: &mut Agent, range: std::ops::Range<u64>) -> Vec<Vec<f64>> {
    let mut actions = Vec::new();
    for e in range {
        let d = agent.decide(&DecideRequest { object_id: 1, episode: e, pre_state: pre(e) }).unwrap();
        let post = vec![d.action[2] * 3.0, 4.0 - d.action[0], 0.1, 0.9, d.action[1], -0.3];
        let reward = 1.0 / (1.0 + (d.action[2] - 0.05).abs() * 4.0);
        agent
            .end_episode(&EndEpisodeRequest {
                object_id: 1,
                episode: e,
                pre_state: pre(e),
                action: d.action.clone(),
                post_state: post,
                reward,
                in_basket: false,
            })
            .unwrap();
        actions.push(d.action);
    }
    actions
}

fn learner(seed: u64) -> Box<dyn Policy> {
    Box::new(
        Learner::new(
            ClassName::RotatingWall,
            Scoring::RewardOfPrediction,
            seed,
            LearnConfig { candidates: 300, learning_starts: 8, ..LearnConfig::default() },
        )
        .unwrap(),
    )
}

/// The agent's whole learned state: tensors (models, optimiser moments, replay) and the JSON of
/// its counters and trust windows.
fn weights(agent: &Agent) -> paprl_agent::policy::PolicyState {
    agent.policy().checkpoint_state().unwrap().expect("a learner has state")
}

#[test]
fn a_restarted_agent_resumes_exactly_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let mut straight = Agent::new(ClassName::RotatingWall, learner(3));
    straight.set_object_id(1);
    let all = drive(&mut straight, 0..40);

    let mut first =
        Agent::new(ClassName::RotatingWall, learner(3)).with_state_dir(dir.path().to_path_buf(), 10).unwrap();
    first.set_object_id(1);
    let before = drive(&mut first, 0..20);
    drop(first); // a checkpoint was written at 20 ended episodes
    assert!(Agent::checkpoint_path(dir.path()).exists());
    let mut resumed =
        Agent::new(ClassName::RotatingWall, learner(3)).with_state_dir(dir.path().to_path_buf(), 10).unwrap();
    resumed.set_object_id(1);
    assert_eq!(resumed.describe().episodes_ended, 20);
    let after = drive(&mut resumed, 20..40);

    assert_eq!([before, after].concat(), all, "the resumed agent chose different actions");
    assert_eq!(
        weights(&resumed),
        weights(&straight),
        "weights, optimiser state, replay or counters differ after resuming"
    );

    // A checkpoint of another method is refused, not half-loaded.
    let dqn: Box<dyn Policy> =
        Box::new(Learner::new(ClassName::RotatingWall, Scoring::QOfState, 3, LearnConfig::default()).unwrap());
    let e = Agent::new(ClassName::RotatingWall, dqn).with_state_dir(dir.path().to_path_buf(), 10).err().unwrap();
    let e = e.to_string();
    assert!(e.contains("pap") && e.contains("dqn"), "{e}");
}

#[test]
fn refused_requests_leave_the_models_untouched() {
    let mut agent = Agent::new(ClassName::RotatingWall, learner(5));
    agent.set_object_id(1);
    drive(&mut agent, 0..12);
    let before = weights(&agent);
    let d = agent.decide(&DecideRequest { object_id: 1, episode: 50, pre_state: pre(50) }).unwrap();
    let good = EndEpisodeRequest {
        object_id: 1,
        episode: 50,
        pre_state: pre(50),
        action: d.action.clone(),
        post_state: paprl_core::features::EXAMPLE_POST_STATE.to_vec(),
        reward: 0.5,
        in_basket: false,
    };
    for bad in [
        EndEpisodeRequest { reward: f64::NAN, ..good.clone() },
        EndEpisodeRequest { reward: -0.1, ..good.clone() },
        EndEpisodeRequest { post_state: vec![0.0; 5], ..good.clone() },
        // A mass no ball has, and a speed no physics gives.
        EndEpisodeRequest { pre_state: [&pre(50)[..8], &[-1.0]].concat(), ..good.clone() },
        EndEpisodeRequest { post_state: vec![1e308, 0.0, 0.0, 0.0, 0.0, 0.0], ..good.clone() },
        EndEpisodeRequest { action: vec![9.0, 9.0, 9.0], ..good.clone() },
        EndEpisodeRequest { episode: 51, ..good.clone() },
    ] {
        assert!(agent.end_episode(&bad).is_err());
    }
    assert!(agent.decide(&DecideRequest { object_id: 1, episode: 52, pre_state: vec![f64::NAN; 9] }).is_err());
    assert_eq!(weights(&agent), before, "a refused request changed the models");
    agent.end_episode(&good).unwrap();
    assert_ne!(weights(&agent), before, "the accepted outcome did not train");
    let d = agent.describe();
    assert_eq!(d.model_in_use, "own");
    assert!(d.trust_factor > 0.0 && d.trust_factor <= 1.0);
}

#[test]
fn a_class_model_file_is_inherited_as_c_q() {
    let dir = tempfile::tempdir().unwrap();
    let mut source =
        Agent::new(ClassName::RotatingWall, learner(11)).with_state_dir(dir.path().to_path_buf(), 1000).unwrap();
    source.set_object_id(1);
    drive(&mut source, 0..30);
    source.checkpoint().unwrap();
    let cfg = LearnConfig {
        class_model: Some(Agent::checkpoint_path(dir.path())),
        candidates: 300,
        ..LearnConfig::default()
    };
    let heir = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 12, cfg).unwrap();
    assert_eq!(heir.model_in_use(), "class", "an object with an inherited c.Q starts on it");
    // c.Q is exactly the source's o.Q: same tensors under the reward model's names.
    let src: Vec<_> =
        weights(&source).tensors.into_iter().filter(|t| t.name.starts_with("q.") && !t.name.contains("adam")).collect();
    let got: Vec<_> = heir.export_q().unwrap();
    assert_eq!(src, got);
    // A model of another architecture is refused with a message naming it.
    let wide = LearnConfig {
        class_model: Some(Agent::checkpoint_path(dir.path())),
        hidden: 2 * paprl_agent::config::DEFAULT_HIDDEN,
        ..LearnConfig::default()
    };
    let e = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 12, wide).err().unwrap().to_string();
    assert!(e.contains("architecture") && e.contains("shape"), "{e}");
}

/// Episodes until the mean reward over the last `window` episodes first reaches `target`.
fn episodes_to_reach(rewards: &[f64], window: usize, target: f64) -> Option<usize> {
    (window..=rewards.len()).find(|&end| rewards[end - window..end].iter().sum::<f64>() / window as f64 >= target)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_object_that_inherits_learns_faster_than_one_from_scratch() {
    use paprl_env::world::{World, WorldConfig};

    let scene = paprl_env::scene::builtin("single-rotating").unwrap();
    let slot = &scene.slots[0];
    // One object of the class learns for 600 episodes; its models are what the class knows.
    let mut teacher = Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 100, small()).unwrap();
    {
        let world = World::new(scene.clone(), WorldConfig { seed: 50, ..WorldConfig::in_process() });
        let teacher_policy =
            Box::new(Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 100, small()).unwrap());
        let handle = join_in_process(&world, slot, "pap", teacher_policy).unwrap();
        let mut runner = world.runner().await;
        for _ in 0..600 {
            world.run_episode(&mut runner).await;
        }
        let pub_ = handle.lock().policy().publication(0).expect("the teacher would publish");
        let to_map = |v: Vec<paprl_agent::model::NamedTensor>| {
            v.into_iter().map(|t| (t.name.clone(), t)).collect::<std::collections::HashMap<_, _>>()
        };
        teacher.inherit_reward(&to_map(pub_.reward), "teacher").unwrap();
        teacher.inherit_transition(&to_map(pub_.transition), "teacher").unwrap();
    }
    let class_q: std::collections::HashMap<_, _> =
        teacher.export_q().unwrap().into_iter().map(|t| (t.name.clone(), t)).collect();
    let class_t: std::collections::HashMap<_, _> = teacher
        .tensors()
        .unwrap()
        .into_iter()
        .filter(|t| t.name.starts_with("transition.") && !t.name.contains("adam"))
        .map(|t| (t.name.clone(), t))
        .collect();

    // New objects on other worlds (seeds): inheriting vs from scratch, 300 episodes each.
    let (window, target) = (50, 0.6);
    let mut report = Vec::new();
    for world_seed in [1u64, 2, 3] {
        let run = async |inherit: bool| -> Vec<f64> {
            let world = World::new(scene.clone(), WorldConfig { seed: world_seed, ..WorldConfig::in_process() });
            let mut l =
                Learner::new(ClassName::RotatingWall, Scoring::RewardOfPrediction, 200 + world_seed, small()).unwrap();
            if inherit {
                l.inherit_reward(&class_q, "class").unwrap();
                l.inherit_transition(&class_t, "class").unwrap();
            }
            join_in_process(&world, slot, "pap", Box::new(l)).unwrap();
            let mut runner = world.runner().await;
            let mut rewards = Vec::new();
            for _ in 0..300 {
                rewards.push(world.run_episode(&mut runner).await.reward);
            }
            rewards
        };
        let heir = run(true).await;
        let fresh = run(false).await;
        let (h, f) = (episodes_to_reach(&heir, window, target), episodes_to_reach(&fresh, window, target));
        eprintln!(
            "world seed {world_seed}: mean reward {window}-episode window reaches {target} after {h:?} (inherited) vs {f:?} (scratch) episodes"
        );
        report.push((h, f));
    }
    for (h, f) in report {
        let h = h.expect("the inheriting object never reached the target in 300 episodes");
        // From scratch needs at least 100 more episodes (ε alone keeps it near random that long).
        assert!(f.is_none_or(|f| f >= h + 100), "inherited {h} vs scratch {f:?}");
    }
}
