//! The class registry over loopback gRPC: versioned uploads and downloads, upload validation
//! that leaves the registry unchanged, bearer-token writes, restart keeping every version, and
//! no acknowledged version lost when the process is SIGKILLed during a burst of uploads.

use std::path::Path;

use paprl_agent::model::{Arch, Mlp};
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use paprl_proto::v1::*;
use paprl_tests::*;
use rand::SeedableRng;
use tonic::Code;
use tonic::transport::Channel;

const EXE: &str = env!("CARGO_BIN_EXE_paprl-under-test");

/// A reward model as an agent exports it: `q.*` tensors of a 9 → h → h → 1 MLP.
fn reward_model(seed: u64, hidden: usize) -> Vec<u8> {
    let m = Mlp::new(Arch { input: 9, hidden, output: 1 }, 1e-3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
        .unwrap();
    paprl_agent::checkpoint::encode(&m.export("q.", false).unwrap(), Default::default()).unwrap()
}

fn put(class: &str, kind: &str, weights: Vec<u8>) -> PutModelRequest {
    PutModelRequest {
        info: Some(ModelInfo {
            class_name: class.into(),
            kind: kind.into(),
            metadata_json: r#"{"hidden": 16}"#.into(),
            producer_object_id: 7,
            trust_factor: 0.5,
            ..Default::default()
        }),
        weights,
    }
}

async fn connect(addr: &str) -> ClassRegistryClient<Channel> {
    ClassRegistryClient::connect(format!("http://{addr}")).await.unwrap()
}

async fn start(store: &Path, token: Option<&str>) -> InProcessRegistry {
    let store = store.display().to_string();
    let mut flags = vec!["--store", store.as_str(), "--max-upload-bytes", "200000"];
    if let Some(t) = token {
        flags.extend(["--token", t]);
    }
    InProcessRegistry::start(&flags).await
}

async fn latest_versions(c: &mut ClassRegistryClient<Channel>) -> Vec<(String, String, u64)> {
    let r = c.list_classes(ListClassesRequest {}).await.unwrap().into_inner();
    r.classes
        .iter()
        .flat_map(|cl| cl.latest.iter().map(|i| (i.class_name.clone(), i.kind.clone(), i.version)))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn versions_round_trip_and_bad_uploads_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let reg = start(dir.path(), None).await;
    let mut c = connect(&reg.addr).await;
    let nf = c
        .get_model(GetModelRequest { class_name: "arc-wall".into(), kind: "reward".into(), version: 0 })
        .await
        .unwrap_err();
    assert_eq!(nf.code(), Code::NotFound);

    let v1 = c.put_model(put("arc-wall", "reward", reward_model(1, 16))).await.unwrap().into_inner().info.unwrap();
    let v2 = c.put_model(put("arc-wall", "reward", reward_model(2, 16))).await.unwrap().into_inner().info.unwrap();
    assert_eq!((v1.version, v2.version), (1, 2));
    let got = c
        .get_model(GetModelRequest { class_name: "arc-wall".into(), kind: "reward".into(), version: 0 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got.info.as_ref().unwrap().version, 2);
    let tensors = paprl_agent::checkpoint::decode(&got.weights).unwrap().tensors;
    let want = paprl_agent::checkpoint::decode(&reward_model(2, 16)).unwrap().tensors;
    assert_eq!(tensors, want, "the latest model is not what was uploaded");
    let old = c
        .get_model(GetModelRequest { class_name: "arc-wall".into(), kind: "reward".into(), version: 1 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        paprl_agent::checkpoint::decode(&old.weights).unwrap().tensors,
        paprl_agent::checkpoint::decode(&reward_model(1, 16)).unwrap().tensors
    );
    let before = latest_versions(&mut c).await;

    let expect = |r: Result<tonic::Response<PutModelResponse>, tonic::Status>, code: Code, needle: &str| {
        let s = r.expect_err("upload should have been refused");
        assert_eq!(s.code(), code, "{s:?}");
        assert!(s.message().contains(needle), "{:?} lacks {needle:?}", s.message());
    };
    expect(c.put_model(PutModelRequest::default()).await, Code::InvalidArgument, "info is required");
    expect(
        c.put_model(put("wall", "reward", reward_model(3, 16))).await,
        Code::InvalidArgument,
        "class_name: unknown class",
    );
    expect(
        c.put_model(put("arc-wall", "policy", reward_model(3, 16))).await,
        Code::InvalidArgument,
        "kind = \"policy\"",
    );
    expect(
        c.put_model(put("arc-wall", "reward", b"not safetensors".to_vec())).await,
        Code::InvalidArgument,
        "do not parse as safetensors",
    );
    expect(
        c.put_model(put("arc-wall", "transition", reward_model(3, 16))).await,
        Code::InvalidArgument,
        "unexpected tensor",
    );
    expect(
        c.put_model(put("arc-wall", "reward", reward_model(3, 8))).await,
        Code::InvalidArgument,
        "tensor q.fc0.bias has shape [8]; expected [16] for hidden 16",
    );
    let mut nan = paprl_agent::model::Mlp::new(
        Arch { input: 9, hidden: 16, output: 1 },
        1e-3,
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(4),
    )
    .unwrap()
    .export("q.", false)
    .unwrap();
    nan[0].data[3] = f32::NAN;
    expect(
        c.put_model(put("arc-wall", "reward", paprl_agent::checkpoint::encode(&nan, Default::default()).unwrap()))
            .await,
        Code::InvalidArgument,
        "non-finite",
    );
    let mut missing = nan.clone();
    missing[0].data[3] = 0.0;
    missing.pop();
    expect(
        c.put_model(put("arc-wall", "reward", paprl_agent::checkpoint::encode(&missing, Default::default()).unwrap()))
            .await,
        Code::InvalidArgument,
        "missing tensors",
    );
    let mut f64s = missing.clone();
    f64s.truncate(1);
    let bytes: Vec<u8> = f64s[0].data.iter().flat_map(|x| f64::from(*x).to_le_bytes()).collect();
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F64, f64s[0].shape.clone(), &bytes).unwrap();
    let f64_file = safetensors::serialize([("q.fc0.weight".to_string(), view)], None).unwrap();
    expect(c.put_model(put("arc-wall", "reward", f64_file)).await, Code::InvalidArgument, "expected F32");
    expect(
        c.put_model(put("arc-wall", "reward", vec![0u8; 300_000])).await,
        Code::ResourceExhausted,
        "--max-upload-bytes",
    );
    let mut bad_meta = put("arc-wall", "reward", reward_model(3, 16));
    bad_meta.info.as_mut().unwrap().metadata_json = "{}".into();
    expect(c.put_model(bad_meta).await, Code::InvalidArgument, "metadata_json");
    // Metadata megabytes long (whose model GetModel could not return), a megabyte-long class
    // name (whose refusal must not echo it back).
    let mut long_meta = put("arc-wall", "reward", reward_model(3, 16));
    long_meta.info.as_mut().unwrap().metadata_json =
        format!("{{\"hidden\": 16, \"pad\": \"{}\"}}", "x".repeat(2 << 20));
    expect(c.put_model(long_meta).await, Code::ResourceExhausted, "info.metadata_json is 2097");
    let s = c.put_model(put(&"c".repeat(1 << 20), "reward", reward_model(3, 16))).await.unwrap_err();
    assert!(s.code() == Code::InvalidArgument && s.message().len() < 200, "{} bytes echoed", s.message().len());
    let mut versioned = put("arc-wall", "reward", reward_model(3, 16));
    versioned.info.as_mut().unwrap().version = 9;
    expect(c.put_model(versioned).await, Code::InvalidArgument, "the registry assigns versions");

    assert_eq!(latest_versions(&mut c).await, before, "a refused upload changed the registry");
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_need_the_token_reads_do_not() {
    let dir = tempfile::tempdir().unwrap();
    let reg = start(dir.path(), Some("s3cret")).await;
    let mut c = connect(&reg.addr).await;
    let s = c.put_model(put("rotating-wall", "reward", reward_model(1, 16))).await.unwrap_err();
    assert_eq!(s.code(), Code::Unauthenticated);
    let mut wrong = tonic::Request::new(put("rotating-wall", "reward", reward_model(1, 16)));
    wrong.metadata_mut().insert("authorization", "Bearer nope".parse().unwrap());
    assert_eq!(c.put_model(wrong).await.unwrap_err().code(), Code::Unauthenticated);
    let mut right = tonic::Request::new(put("rotating-wall", "reward", reward_model(1, 16)));
    right.metadata_mut().insert("authorization", "Bearer s3cret".parse().unwrap());
    assert_eq!(c.put_model(right).await.unwrap().into_inner().info.unwrap().version, 1);
    // Reads stay open.
    c.get_model(GetModelRequest { class_name: "rotating-wall".into(), kind: "reward".into(), version: 1 })
        .await
        .unwrap();
    assert_eq!(latest_versions(&mut c).await.len(), 1);
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_keeps_every_version() {
    let dir = tempfile::tempdir().unwrap();
    let reg = start(dir.path(), None).await;
    let mut c = connect(&reg.addr).await;
    for s in 0..3 {
        c.put_model(put("arc-wall", "reward", reward_model(s, 16))).await.unwrap();
    }
    reg.stop().await;
    let reg = start(dir.path(), None).await;
    let mut c = connect(&reg.addr).await;
    assert_eq!(latest_versions(&mut c).await, vec![("arc-wall".to_string(), "reward".to_string(), 3)]);
    for v in 1..=3 {
        let m = c
            .get_model(GetModelRequest { class_name: "arc-wall".into(), kind: "reward".into(), version: v })
            .await
            .unwrap()
            .into_inner();
        let want = paprl_agent::checkpoint::decode(&reward_model(v - 1, 16)).unwrap().tensors;
        assert_eq!(paprl_agent::checkpoint::decode(&m.weights).unwrap().tensors, want, "version {v}");
    }
    // The next upload continues the numbering.
    assert_eq!(
        c.put_model(put("arc-wall", "reward", reward_model(9, 16))).await.unwrap().into_inner().info.unwrap().version,
        4
    );
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_acknowledged_version_is_lost_to_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let args = |store: &Path| -> Vec<String> { vec!["registry".into(), "--store".into(), store.display().to_string()] };
    let mut proc = launch::spawn(Path::new(EXE), dir.path(), "registry", &args(&store)).await.unwrap();
    launch::wait_healthy(&proc.addr, "paprl.v1.ClassRegistry", TIMEOUT).await.unwrap();
    let mut c = connect(&proc.addr).await;
    // A burst of concurrent uploads; the process is killed while they are in flight.
    let mut acked = Vec::new();
    let mut tasks = tokio::task::JoinSet::new();
    for s in 0..60u64 {
        let mut c = c.clone();
        tasks.spawn(async move { (s, c.put_model(put("rotating-wall", "reward", reward_model(s, 16))).await) });
        if s == 30 {
            // Wait for some acknowledgements, then kill mid-burst.
            while acked.len() < 10 {
                let (seed, r) = tasks.join_next().await.unwrap().unwrap();
                if let Ok(resp) = r {
                    acked.push((seed, resp.into_inner().info.unwrap().version));
                }
            }
            proc.kill().await;
        }
    }
    while let Some(done) = tasks.join_next().await {
        let (seed, r) = done.unwrap();
        if let Ok(resp) = r {
            acked.push((seed, resp.into_inner().info.unwrap().version));
        }
    }
    assert!(acked.len() >= 10 && acked.len() < 60, "the kill did not land mid-burst ({} acked)", acked.len());
    let mut proc = launch::spawn(Path::new(EXE), dir.path(), "registry2", &args(&store)).await.unwrap();
    launch::wait_healthy(&proc.addr, "paprl.v1.ClassRegistry", TIMEOUT).await.unwrap();
    c = connect(&proc.addr).await;
    for (seed, version) in &acked {
        let m = c
            .get_model(GetModelRequest { class_name: "rotating-wall".into(), kind: "reward".into(), version: *version })
            .await
            .unwrap()
            .into_inner();
        let want = paprl_agent::checkpoint::decode(&reward_model(*seed, 16)).unwrap().tensors;
        assert_eq!(
            paprl_agent::checkpoint::decode(&m.weights).unwrap().tensors,
            want,
            "acknowledged version {version} lost or wrong"
        );
    }
    assert!(proc.stop().await);
}
