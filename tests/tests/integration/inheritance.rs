//! Plug and play through the registry: a learning object publishes its class models; an object
//! that joins later inherits them (it starts on c.Q); an agent whose registry is unreachable
//! starts fresh and inherits once the registry appears.

use paprl_proto::v1::*;
use paprl_tests::*;

const FAST: [&str; 4] = ["--candidates", "1000", "--epsilon-decay-episodes", "60"];

async fn describe(agent: &InProcessAgent) -> DescribeResponse {
    agent.client().await.describe(DescribeRequest {}).await.unwrap().into_inner()
}

async fn latest(reg: &str, kind: &str) -> Option<u64> {
    let mut c = class_registry_client::ClassRegistryClient::connect(format!("http://{reg}")).await.unwrap();
    c.get_model(GetModelRequest { class_name: "rotating-wall".into(), kind: kind.into(), version: 0 })
        .await
        .ok()
        .map(|r| r.into_inner().info.unwrap().version)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_later_object_inherits_what_its_class_learned() {
    let store = tempfile::tempdir().unwrap();
    let reg = InProcessRegistry::start(&["--store", store.path().to_str().unwrap(), "--token", "t0k"]).await;
    let env = InProcessEnv::start(&["--scene", "single-rotating", "--seed", "4"]).await;
    let mut flags = vec!["--env", &env.addr, "--class", "rotating-wall", "--method", "pap", "--seed", "1"];
    flags.extend(["--registry", &reg.addr, "--token", "t0k", "--publish-after", "40", "--publish-every", "40"]);
    flags.extend(FAST);
    let first = InProcessAgent::start(&flags).await;
    let mut c = env.client().await;
    wait_objects(&mut c, 1).await;
    assert_eq!(describe(&first).await.class_model, "fresh", "nothing to inherit yet");
    run_episodes(&mut c, 120).await;
    // It published (own TF at least the fresh c.Q's) at 40, 80 and 120 episodes, both kinds.
    let published = eventually("published models", TIMEOUT, || {
        let r = reg.addr.clone();
        async move { latest(&r, "reward").await.filter(|&v| v >= 1) }
    })
    .await;
    assert!(latest(&reg.addr, "transition").await.is_some());
    first.stop().await; // leaving publishes once more
    wait_objects(&mut c, 0).await;
    let final_version = eventually("the publication on leaving", TIMEOUT, || {
        let r = reg.addr.clone();
        async move { latest(&r, "reward").await.filter(|&v| v > published) }
    })
    .await;

    let mut flags =
        vec!["--env", &env.addr, "--class", "rotating-wall", "--method", "pap", "--seed", "2", "--registry", &reg.addr];
    flags.extend(FAST);
    let heir = InProcessAgent::start(&flags).await;
    wait_objects(&mut c, 1).await;
    let d = describe(&heir).await;
    assert_eq!(d.model_in_use, "class", "the new object does not start on its class's model");
    // The latest version when it joined: at least the one published on leaving (a periodic
    // publication still in flight then may land just after).
    let inherited: u64 = d.class_model.rsplit(" v").next().and_then(|v| v.parse().ok()).expect("a registry version");
    assert!(
        d.class_model.contains("rotating-wall reward") && inherited >= final_version,
        "inherited {:?}, latest was v{final_version}",
        d.class_model
    );
    let r = run_episodes(&mut c, 10).await;
    let acted: Vec<&ObjectOutcome> = r.iter().flat_map(|e| &e.objects).filter(|o| o.acted).collect();
    assert!(!acted.is_empty(), "the heir never acted: nothing was checked");
    assert!(acted.iter().all(|o| o.model_in_use == "class"), "the heir acted on its own model: {acted:?}");
    heir.stop().await;
    env.stop().await;
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_registry_means_fresh_models_then_inheritance_in_the_background() {
    // The registry's port, held but refusing connections until the registry appears on it.
    let (socket, addr) = reserve_port();
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let mut flags = vec!["--env", &env.addr, "--class", "rotating-wall", "--method", "pap", "--registry", &addr];
    flags.extend(FAST);
    let agent = InProcessAgent::start(&flags).await;
    let mut c = env.client().await;
    wait_objects(&mut c, 1).await;
    assert_eq!(describe(&agent).await.class_model, "fresh");
    run_episodes(&mut c, 3).await; // the world does not wait for the registry

    // The registry appears with a class model; the agent picks it up by itself.
    let store = tempfile::tempdir().unwrap();
    let listener = socket.listen(128).unwrap();
    let reg = InProcessRegistry::start_on(Some(listener), &["--store", store.path().to_str().unwrap()]).await;
    let m = paprl_agent::learner::Learner::new(
        paprl_core::ClassName::RotatingWall,
        paprl_agent::learner::Scoring::RewardOfPrediction,
        9,
        Default::default(),
    )
    .unwrap();
    let weights = paprl_agent::checkpoint::encode(&m.export_q().unwrap(), Default::default()).unwrap();
    let mut rc = class_registry_client::ClassRegistryClient::connect(format!("http://{addr}")).await.unwrap();
    rc.put_model(PutModelRequest {
        info: Some(ModelInfo {
            class_name: "rotating-wall".into(),
            kind: "reward".into(),
            metadata_json: format!(r#"{{"hidden": {}}}"#, paprl_agent::config::DEFAULT_HIDDEN),
            ..Default::default()
        }),
        weights,
    })
    .await
    .unwrap();
    let source = eventually("background inheritance", TIMEOUT, || {
        let a = agent.addr.clone();
        async move {
            let mut c = object_agent_client::ObjectAgentClient::connect(format!("http://{a}")).await.ok()?;
            let d = c.describe(DescribeRequest {}).await.ok()?.into_inner();
            d.class_model.contains("reward v1").then_some(d.class_model)
        }
    })
    .await;
    assert!(source.contains(&addr), "{source}");
    agent.stop().await;
    env.stop().await;
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pretrain_publishes_a_transition_model_objects_can_plug_in() {
    let store = tempfile::tempdir().unwrap();
    let reg = InProcessRegistry::start(&["--store", store.path().to_str().unwrap()]).await;
    let spec = paprl_lab::pretrain::PretrainSpec {
        class: paprl_core::ClassName::ArcWall,
        size: None,
        episodes: 3000,
        epochs: 40,
        hidden: paprl_agent::config::DEFAULT_HIDDEN,
        seed: 0,
        threads: 2,
        hidden_entries: Vec::new(),
    };
    let model =
        tokio::task::spawn_blocking(move || paprl_lab::pretrain::pretrain(&spec, || {})).await.unwrap().unwrap();
    assert_eq!(model.publish(&reg.addr, None).await.unwrap(), 1);
    let mut c = class_registry_client::ClassRegistryClient::connect(format!("http://{}", reg.addr)).await.unwrap();
    let m = c
        .get_model(GetModelRequest { class_name: "arc-wall".into(), kind: "transition".into(), version: 0 })
        .await
        .unwrap()
        .into_inner();
    let info = m.info.unwrap();
    assert_eq!(info.version, 1);
    assert!(info.metadata_json.contains("\"pretrained\":true"), "{}", info.metadata_json);
    assert!(info.loss > 0.0 && info.loss < 1.0, "held-out MSE {} is no better than predicting the mean", info.loss);
    let tensors = paprl_agent::checkpoint::decode(&m.weights).unwrap().tensors;
    let mut l = paprl_agent::learner::Learner::new(
        paprl_core::ClassName::ArcWall,
        paprl_agent::learner::Scoring::RewardOfPrediction,
        1,
        Default::default(),
    )
    .unwrap();
    l.inherit_transition(&tensors, "registry").unwrap();
    // What was published is exactly what was trained.
    let trained: std::collections::HashMap<_, _> = model.tensors.iter().map(|t| (t.name.clone(), t.clone())).collect();
    assert_eq!(tensors, trained);
    reg.stop().await;
}
