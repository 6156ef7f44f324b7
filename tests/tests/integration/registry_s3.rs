//! The class registry on a real S3 API: moto's S3 server (`deploy/s3/moto-server.py`, from
//! PyPI's `moto[server]`), reached through a TCP relay this test can cut. Publish, restart and
//! read every version back; concurrent puts get distinct dense versions; two registries on one
//! bucket never overwrite each other (`If-None-Match: *`); the store vanishing in the middle of
//! a burst of uploads loses no acknowledged version and leaves the registry serving; and a put
//! that lands while its answer is lost leaves the index and the store agreeing.
//!
//! moto keeps its objects in memory, so killing moto itself would erase the bucket and prove
//! nothing about the registry; what the registry sees of a killed S3 server — its connections
//! cut, new ones refused, then the server back at the same address — is produced by killing the
//! relay between them.
//!
//! `.ci/run` installs moto and sets `PAPRL_REQUIRE_S3=1`, so there the test fails when moto is
//! missing; elsewhere it prints that it skipped, and why.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use paprl_agent::model::{Arch, Mlp};
use paprl_proto::v1::class_registry_client::ClassRegistryClient;
use paprl_proto::v1::*;
use paprl_tests::*;
use rand::SeedableRng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;
use tonic::Code;
use tonic::transport::Channel;

const BUCKET: &str = "paprl-test";

fn moto_available() -> bool {
    Command::new("python3")
        .args(["-c", "import moto.server, boto3"])
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// moto's server as a child process; killed when dropped.
struct S3Server {
    child: Child,
    addr: String,
}

impl S3Server {
    fn start(log: &std::path::Path) -> S3Server {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/s3/moto-server.py");
        let mut child = Command::new("python3")
            .arg(script)
            .args([BUCKET, "--until-stdin-closes"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .expect("python3 starts");
        // The first line is READY host:port (bounded: the child exits if moto fails to start,
        // which ends the read).
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let addr = line.trim().strip_prefix("READY ").unwrap_or_else(|| {
            panic!("moto did not start ({line:?}); see {}", log.display());
        });
        S3Server { addr: addr.to_string(), child }
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A TCP relay on a fixed loopback port in front of the S3 server. `kill` drops the listener
/// and every connection at once; `start` serves the same port again.
struct Relay {
    port: u16,
    upstream: String,
    /// While set, the server's answers are not passed on: the next bytes from the server make
    /// the relay hang up on the client instead (a request that landed, its answer lost).
    swallow: Arc<AtomicBool>,
    tasks: Option<Arc<tokio::sync::Mutex<JoinSet<()>>>>,
    accept: Option<tokio::task::JoinHandle<()>>,
}

impl Relay {
    async fn new(upstream: &str) -> Relay {
        let port = TcpListener::bind("127.0.0.1:0").await.unwrap().local_addr().unwrap().port();
        let mut r = Relay { port, upstream: upstream.into(), swallow: Default::default(), tasks: None, accept: None };
        r.start().await;
        r
    }

    fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    async fn start(&mut self) {
        let listener = eventually("the relay's port to be free again", TIMEOUT, || async {
            TcpListener::bind(("127.0.0.1", self.port)).await.ok()
        })
        .await;
        let tasks = Arc::new(tokio::sync::Mutex::new(JoinSet::new()));
        let (upstream, conns, swallow) = (self.upstream.clone(), tasks.clone(), self.swallow.clone());
        self.accept = Some(tokio::spawn(async move {
            while let Ok((down, _)) = listener.accept().await {
                let (upstream, swallow) = (upstream.clone(), swallow.clone());
                conns.lock().await.spawn(async move {
                    let Ok(up) = TcpStream::connect(&upstream).await else { return };
                    let ((mut dr, mut dw), (mut ur, mut uw)) = (down.into_split(), up.into_split());
                    let to_server = async {
                        let _ = tokio::io::copy(&mut dr, &mut uw).await;
                        let _ = uw.shutdown().await;
                        std::future::pending::<()>().await
                    };
                    let to_client = async {
                        let mut buf = vec![0u8; 64 << 10];
                        while let Ok(n @ 1..) = ur.read(&mut buf).await {
                            if swallow.load(Ordering::SeqCst) || dw.write_all(&buf[..n]).await.is_err() {
                                break;
                            }
                        }
                    };
                    // The connection ends when the server's side does (or an answer is swallowed).
                    tokio::select! { _ = to_server => {}, _ = to_client => {} }
                });
            }
        }));
        self.tasks = Some(tasks);
    }

    async fn kill(&mut self) {
        if let Some(a) = self.accept.take() {
            a.abort();
            let _ = a.await;
        }
        if let Some(t) = self.tasks.take() {
            t.lock().await.shutdown().await;
        }
    }
}

fn reward_model(seed: u64) -> Vec<u8> {
    let m = Mlp::new(Arch { input: 9, hidden: 16, output: 1 }, 1e-3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
        .unwrap();
    paprl_agent::checkpoint::encode(&m.export("q.", false).unwrap(), Default::default()).unwrap()
}

fn tensors(bytes: &[u8]) -> std::collections::HashMap<String, paprl_agent::model::NamedTensor> {
    paprl_agent::checkpoint::decode(bytes).unwrap().tensors
}

fn put(class: &str, seed: u64) -> PutModelRequest {
    PutModelRequest {
        info: Some(ModelInfo {
            class_name: class.into(),
            kind: "reward".into(),
            metadata_json: r#"{"hidden": 16}"#.into(),
            producer_object_id: seed,
            trust_factor: 0.5,
            ..Default::default()
        }),
        weights: reward_model(seed),
    }
}

async fn registry_on(relay: &Relay, prefix: &str) -> InProcessRegistry {
    let store = format!("s3://{BUCKET}/{prefix}");
    let endpoint = format!("aws_endpoint={}", relay.endpoint());
    InProcessRegistry::start(&[
        "--store",
        &store,
        "--store-option",
        &endpoint,
        "--store-option",
        "aws_allow_http=true",
        "--store-option",
        "aws_region=us-east-1",
        "--store-option",
        "aws_access_key_id=test",
        "--store-option",
        "aws_secret_access_key=test",
        "--max-upload-bytes",
        "200000",
    ])
    .await
}

async fn connect(addr: &str) -> ClassRegistryClient<Channel> {
    ClassRegistryClient::connect(format!("http://{addr}")).await.unwrap()
}

async fn get(
    c: &mut ClassRegistryClient<Channel>,
    class: &str,
    version: u64,
) -> Result<GetModelResponse, tonic::Status> {
    c.get_model(GetModelRequest { class_name: class.into(), kind: "reward".into(), version })
        .await
        .map(|r| r.into_inner())
}

async fn latest(c: &mut ClassRegistryClient<Channel>, class: &str) -> u64 {
    get(c, class, 0).await.map_or(0, |m| m.info.unwrap().version)
}

/// Every (seed, version) acknowledged reads back as exactly that seed's tensors.
async fn assert_all_readable(c: &mut ClassRegistryClient<Channel>, class: &str, acked: &[(u64, u64)]) {
    for (seed, version) in acked {
        let m = get(c, class, *version).await.unwrap_or_else(|s| panic!("acknowledged version {version}: {s:?}"));
        assert_eq!(tensors(&m.weights), tensors(&reward_model(*seed)), "version {version} is not seed {seed}'s model");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_registry_keeps_every_version_on_s3() {
    if !moto_available() {
        assert!(std::env::var_os("PAPRL_REQUIRE_S3").is_none(), "python3 with moto[server] is required here");
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "the_registry_keeps_every_version_on_s3: SKIPPED: python3 with moto[server] not found \
             (pip install 'moto[server]' to run it; .ci/run does and sets PAPRL_REQUIRE_S3=1)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let s3 = S3Server::start(&dir.path().join("moto.log"));
    let mut relay = Relay::new(&s3.addr).await;

    // Publish, restart, read every version back; the numbering continues.
    let reg = registry_on(&relay, "world-a").await;
    let mut c = connect(&reg.addr).await;
    let mut acked = Vec::new();
    for seed in 0..3 {
        acked.push((seed, c.put_model(put("arc-wall", seed)).await.unwrap().into_inner().info.unwrap().version));
    }
    assert_eq!(acked.iter().map(|a| a.1).collect::<Vec<_>>(), vec![1, 2, 3]);
    reg.stop().await;
    let reg = registry_on(&relay, "world-a").await;
    let mut c = connect(&reg.addr).await;
    assert_eq!(latest(&mut c, "arc-wall").await, 3, "a restart lost versions");
    assert_all_readable(&mut c, "arc-wall", &acked).await;

    // Concurrent puts: every one acknowledged, with distinct versions continuing densely.
    let mut burst = JoinSet::new();
    for seed in 10..34u64 {
        let mut c = c.clone();
        burst.spawn(async move { (seed, c.put_model(put("arc-wall", seed)).await) });
    }
    while let Some(done) = burst.join_next().await {
        let (seed, r) = done.unwrap();
        acked.push((
            seed,
            r.unwrap_or_else(|s| panic!("concurrent put {seed}: {s:?}")).into_inner().info.unwrap().version,
        ));
    }
    let mut versions: Vec<u64> = acked.iter().map(|a| a.1).collect();
    versions.sort_unstable();
    assert_eq!(versions, (1..=27).collect::<Vec<_>>(), "versions are not distinct and dense");
    assert_all_readable(&mut c, "arc-wall", &acked).await;

    // A second registry on the same bucket and prefix: it does not know of the first one's next
    // version when it writes, and S3's conditional put keeps either from overwriting the other.
    let other = registry_on(&relay, "world-a").await;
    let mut c2 = connect(&other.addr).await;
    let v_first = c.put_model(put("arc-wall", 40)).await.unwrap().into_inner().info.unwrap().version;
    let v_second = c2.put_model(put("arc-wall", 41)).await.unwrap().into_inner().info.unwrap().version;
    assert_eq!((v_first, v_second), (28, 29), "the second registry should have skipped the version the first wrote");
    acked.extend([(40, v_first), (41, v_second)]);
    other.stop().await;
    assert_all_readable(&mut c, "arc-wall", &acked[..acked.len() - 1]).await;

    // The store unreachable: a publication fails fast with UNAVAILABLE, reads of the index
    // still answer, and nothing changes.
    relay.kill().await;
    let before = c.list_classes(ListClassesRequest {}).await.unwrap().into_inner();
    let s = c.put_model(put("arc-wall", 50)).await.unwrap_err();
    assert_eq!(s.code(), Code::Unavailable, "{s:?}");
    assert_eq!(c.list_classes(ListClassesRequest {}).await.unwrap().into_inner(), before);
    launch::wait_healthy(&reg.addr, "paprl.v1.ClassRegistry", TIMEOUT).await.unwrap();
    relay.start().await;

    // The store killed in the middle of a burst and back shortly after: every acknowledged
    // version is kept with its own content; failures are UNAVAILABLE, never a wrong answer.
    const BURST: u64 = 60;
    let answered = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut burst = JoinSet::new();
    let mut burst_acked = Vec::new();
    let mut unavailable = 0;
    for seed in 1000..1000 + BURST {
        let (mut c, answered) = (c.clone(), answered.clone());
        burst.spawn(async move {
            let r = c.put_model(put("rotating-wall", seed)).await;
            answered.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            (seed, r)
        });
    }
    let mut record = |seed: u64, r: Result<tonic::Response<PutModelResponse>, tonic::Status>| match r {
        Ok(resp) => burst_acked.push((seed, resp.into_inner().info.unwrap().version)),
        Err(s) => {
            assert_eq!(s.code(), Code::Unavailable, "seed {seed}: {s:?}");
            unavailable += 1;
        }
    };
    for _ in 0..5 {
        let (seed, r) = burst.join_next().await.unwrap().unwrap();
        record(seed, r);
    }
    relay.kill().await;
    let at_kill = answered.load(std::sync::atomic::Ordering::SeqCst);
    assert!(at_kill < BURST, "the burst was over before the store went away");
    tokio::time::sleep(Duration::from_millis(300)).await; // an outage, not a fixed wait on a state
    relay.start().await;
    while let Some(done) = burst.join_next().await {
        let (seed, r) = done.unwrap();
        record(seed, r);
    }
    let n = burst_acked.len();
    assert!(n >= 5, "only {n} of the burst acknowledged");
    eprintln!(
        "S3 burst: {at_kill} of {BURST} answered when the store went away; {n} acknowledged, \
         {unavailable} UNAVAILABLE"
    );
    let mut vs: Vec<u64> = burst_acked.iter().map(|a| a.1).collect();
    vs.sort_unstable();
    vs.dedup();
    assert_eq!(vs.len(), n, "two acknowledgements share a version");
    assert_all_readable(&mut c, "rotating-wall", &burst_acked).await;

    // A put that lands in the store but whose answer is lost: whatever the registry answered,
    // its index and the store agree afterwards, and the next put goes past that version.
    relay.swallow.store(true, Ordering::SeqCst);
    let lost = c.put_model(put("rotating-wall", 300)).await;
    relay.swallow.store(false, Ordering::SeqCst);
    let after = c.put_model(put("rotating-wall", 301)).await.unwrap().into_inner().info.unwrap().version;
    assert!(after > *vs.last().unwrap());
    let landed = get(&mut c, "rotating-wall", after - 1).await.unwrap();
    assert_eq!(
        tensors(&landed.weights),
        tensors(&reward_model(300)),
        "the lost answer's put is not the version before"
    );
    match lost {
        Ok(resp) => {
            assert_eq!(resp.get_ref().info.as_ref().unwrap().version, after - 1);
            burst_acked.push((300, after - 1));
        }
        Err(s) => assert_eq!(s.code(), Code::Unavailable, "{s:?}"),
    }
    burst_acked.push((301, after));
    reg.stop().await;

    // A restart reads the bucket: all acknowledged versions of both lines, right content.
    let reg = registry_on(&relay, "world-a").await;
    let mut c = connect(&reg.addr).await;
    assert_all_readable(&mut c, "arc-wall", &acked).await;
    assert_all_readable(&mut c, "rotating-wall", &burst_acked).await;
    assert_eq!(latest(&mut c, "rotating-wall").await, after);
    // Another prefix of the same bucket is another registry's world: empty.
    let fresh = registry_on(&relay, "world-b").await;
    assert_eq!(latest(&mut connect(&fresh.addr).await, "arc-wall").await, 0);
    fresh.stop().await;
    reg.stop().await;
    relay.kill().await;
}
