//! Every RPC of the three services, as a client built from the protos alone (or a fuzzer) might
//! call them, in two tables: bytes no generated client would send (garbage, a field 1 of the
//! wrong wire type), and well-formed requests with bad values (empty, malformed, out of range,
//! non-finite, oversized, and a newer client's field this version does not know). Each gets
//! its exact status, the servers stay SERVING, and nothing they hold changes (the env's objects
//! and episode index, the agent's counters, the registry's versions).

use bytes::{Buf, BufMut};
use paprl_proto::v1::*;
use paprl_tests::*;
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

/// Sends and receives message bodies as they are.
#[derive(Clone, Copy, Default)]
struct Raw;
struct RawEncoder;
struct RawDecoder;

impl Encoder for RawEncoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawDecoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let n = src.remaining();
        Ok(Some(src.copy_to_bytes(n).to_vec()))
    }
}

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;
    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }
    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

async fn grpc(addr: &str) -> tonic::client::Grpc<tonic::transport::Channel> {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    let mut grpc = tonic::client::Grpc::new(ch);
    grpc.ready().await.unwrap();
    grpc
}

fn request(body: Vec<u8>) -> tonic::Request<Vec<u8>> {
    with_metadata(body, &[("x-paprl-object-secret", SECRET), ("authorization", "Bearer wrong")])
}

async fn call(addr: &str, path: &'static str, body: Vec<u8>) -> Result<Vec<u8>, tonic::Status> {
    let path = http::uri::PathAndQuery::from_static(path);
    grpc(addr).await.unary(request(body), path, Raw).await.map(|r| r.into_inner())
}

/// Opens a server-streaming call: `Ok` once the server accepted it (its headers arrived).
async fn open(addr: &str, path: &'static str, body: Vec<u8>) -> Result<Vec<u8>, tonic::Status> {
    let path = http::uri::PathAndQuery::from_static(path);
    grpc(addr).await.server_streaming(request(body), path, Raw).await.map(|_| Vec::new())
}

/// The three servers of a world (a registry, an env with one joined agent, which ran five
/// episodes), and what the tables must leave unchanged.
struct World {
    _store: tempfile::TempDir,
    reg: InProcessRegistry,
    env: InProcessEnv,
    agent: InProcessAgent,
}

type Snapshot = (ListObjectsResponse, u64, (u64, u64, u64), ListClassesResponse);

impl World {
    async fn start() -> World {
        let store = tempfile::tempdir().unwrap();
        let reg = InProcessRegistry::start(&["--store", store.path().to_str().unwrap()]).await;
        let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
        let agent =
            InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--object-secret", SECRET]).await;
        let mut c = env.client().await;
        wait_objects(&mut c, 1).await;
        run_episodes(&mut c, 5).await;
        World { _store: store, reg, env, agent }
    }

    async fn snapshot(&self) -> Snapshot {
        let mut c = self.env.client().await;
        let mut a = self.agent.client().await;
        let mut r =
            class_registry_client::ClassRegistryClient::connect(format!("http://{}", self.reg.addr)).await.unwrap();
        let objects = c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner();
        let next = c.get_scene(GetSceneRequest {}).await.unwrap().into_inner().next_episode;
        let d = a.describe(DescribeRequest {}).await.unwrap().into_inner();
        let classes = r.list_classes(ListClassesRequest {}).await.unwrap().into_inner();
        (objects, next, (d.decisions, d.episodes_ended, d.rejected_end_episodes), classes)
    }

    async fn assert_serving(&self) {
        for (addr, service) in [
            (&self.env.addr, "paprl.v1.Environment"),
            (&self.agent.addr, "paprl.v1.ObjectAgent"),
            (&self.reg.addr, "paprl.v1.ClassRegistry"),
        ] {
            launch::wait_healthy(addr, service, std::time::Duration::from_secs(5)).await.expect("still SERVING");
        }
    }

    async fn stop(self) {
        self.agent.stop().await;
        self.env.stop().await;
        self.reg.stop().await;
    }
}

const SECRET: &str = "the-secret-of-the-wire-test-agent";
/// Not a protobuf message: a field tag whose varint never ends.
const GARBAGE: [u8; 6] = [0xff, 0xff, 0xff, 0xff, 0xff, 0xff];
/// Field 1 as a varint (for methods whose field 1 is a string or a message).
const VARINT_FIELD_1: [u8; 2] = [0x08, 0x01];
/// Field 1 as a length-delimited "A" (for methods whose field 1 is a number).
const BYTES_FIELD_1: [u8; 3] = [0x0a, 0x01, 0x41];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_bytes_on_every_rpc_get_their_status_and_change_nothing() {
    let world = World::start().await;
    let before = world.snapshot().await;

    // (server, method, wrong-type body when the method has a field 1).
    let (e, g, q) = (world.env.addr.as_str(), world.agent.addr.as_str(), world.reg.addr.as_str());
    let table: [(&str, &'static str, Option<&[u8]>); 15] = [
        (e, "/paprl.v1.Environment/Join", Some(&VARINT_FIELD_1)),
        (e, "/paprl.v1.Environment/Leave", Some(&BYTES_FIELD_1)),
        (e, "/paprl.v1.Environment/Heartbeat", Some(&BYTES_FIELD_1)),
        (e, "/paprl.v1.Environment/ListObjects", None),
        (e, "/paprl.v1.Environment/GetScene", None),
        (e, "/paprl.v1.Environment/RunEpisodes", Some(&BYTES_FIELD_1)),
        (e, "/paprl.v1.Environment/WatchEpisodes", None),
        (g, "/paprl.v1.ObjectAgent/Decide", Some(&BYTES_FIELD_1)),
        (g, "/paprl.v1.ObjectAgent/EndEpisode", Some(&BYTES_FIELD_1)),
        (g, "/paprl.v1.ObjectAgent/Describe", None),
        (g, "/paprl.v1.ObjectAgent/Removed", Some(&BYTES_FIELD_1)),
        (q, "/paprl.v1.ClassRegistry/ListClasses", None),
        (q, "/paprl.v1.ClassRegistry/GetModel", Some(&VARINT_FIELD_1)),
        (q, "/paprl.v1.ClassRegistry/PutModel", Some(&VARINT_FIELD_1)),
        (q, "/paprl.v1.ClassRegistry/WatchModels", Some(&VARINT_FIELD_1)),
    ];
    for (addr, path, wrong_type) in table {
        let mut bodies = vec![("garbage", GARBAGE.to_vec())];
        if let Some(w) = wrong_type {
            bodies.push(("field 1 of the wrong wire type", w.to_vec()));
        }
        for (what, body) in bodies {
            let s = call(addr, path, body).await.expect_err(&format!("{path} took {what}"));
            // gRPC's status-code table: a request that does not parse is INTERNAL.
            assert_eq!(s.code(), Code::Internal, "{path}, {what}: {s:?}");
            assert!(s.message().contains("decode") || s.message().contains("invalid"), "{path}, {what}: {s:?}");
        }
    }
    world.assert_serving().await;
    assert_eq!(world.snapshot().await, before, "a malformed request changed state");
    world.stop().await;
}

/// (server, method, streaming, what, body, code, words the message must contain).
type Row<'a> = (&'a str, &'static str, bool, &'a str, Vec<u8>, Code, &'a str);

/// A field number no version of the protocol uses (15, varint): a newer client's request.
const UNKNOWN_FIELD: [u8; 2] = [0x78, 0x01];

fn enc(m: impl prost::Message) -> Vec<u8> {
    m.encode_to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_values_on_every_rpc_get_their_exact_status_and_change_nothing() {
    use paprl_core::features::{EXAMPLE_POST_STATE, EXAMPLE_PRE_STATE};
    let world = World::start().await;
    let before = world.snapshot().await;
    let id = before.0.objects[0].object_id;
    let (e, g, q) = (world.env.addr.as_str(), world.agent.addr.as_str(), world.reg.addr.as_str());
    let join = |f: &dyn Fn(&mut JoinRequest)| {
        let mut r = JoinRequest {
            class_name: "rotating-wall".into(),
            endpoint: "127.0.0.1:1".into(),
            schema: Some(paprl_core::features::schema()),
            ..Default::default()
        };
        f(&mut r);
        enc(r)
    };
    let decide = |f: &dyn Fn(&mut Vec<f64>)| {
        let mut pre = EXAMPLE_PRE_STATE.to_vec();
        f(&mut pre);
        enc(DecideRequest { object_id: id, episode: 1000, pre_state: pre })
    };
    let end = |reward: f64, episode: u64| {
        enc(EndEpisodeRequest {
            object_id: id,
            episode,
            pre_state: EXAMPLE_PRE_STATE.to_vec(),
            action: vec![0.5, 0.5, 0.0],
            post_state: EXAMPLE_POST_STATE.to_vec(),
            reward,
            in_basket: false,
        })
    };
    let get = |class: &str, kind: &str, version: u64| {
        enc(GetModelRequest { class_name: class.into(), kind: kind.into(), version })
    };
    let put_meta = |meta: String| {
        enc(PutModelRequest {
            info: Some(ModelInfo {
                class_name: "arc-wall".into(),
                kind: "reward".into(),
                metadata_json: meta,
                ..Default::default()
            }),
            weights: vec![1, 2, 3],
        })
    };
    let megabyte = "x".repeat(1 << 20);
    let ok = tonic::Code::Ok;
    #[rustfmt::skip]
    let table: Vec<Row> = vec![
        (e, "/paprl.v1.Environment/Join", false, "empty", Vec::new(), Code::InvalidArgument, "class_name is required"),
        (e, "/paprl.v1.Environment/Join", false, "unknown class", join(&|r| r.class_name = "wall".into()), Code::InvalidArgument, "unknown class"),
        (e, "/paprl.v1.Environment/Join", false, "1 MB class name", join(&|r| r.class_name = megabyte.clone()), Code::InvalidArgument, "class_name"),
        (e, "/paprl.v1.Environment/Join", false, "5 MiB request", join(&|r| r.class_name = "x".repeat(5 << 20)), Code::ResourceExhausted, "--max-message-bytes"),
        (e, "/paprl.v1.Environment/Join", false, "endpoint ftp://x:1", join(&|r| r.endpoint = "ftp://x:1".into()), Code::InvalidArgument, "endpoint"),
        (e, "/paprl.v1.Environment/Join", false, "endpoint port 99999", join(&|r| r.endpoint = "localhost:99999".into()), Code::InvalidArgument, "endpoint"),
        (e, "/paprl.v1.Environment/Join", false, "the env's own address", join(&|r| r.endpoint = e.into()), Code::InvalidArgument, "own address"),
        (e, "/paprl.v1.Environment/Join", false, "non-finite position", join(&|r| r.position = Some(Vec2 { x: f64::NAN, y: 1.0 })), Code::InvalidArgument, "must be finite"),
        (e, "/paprl.v1.Environment/Join", false, "no schema", join(&|r| r.schema = None), Code::InvalidArgument, "schema is required"),
        (e, "/paprl.v1.Environment/Leave", false, "object 0", enc(LeaveRequest { object_id: 0 }), Code::InvalidArgument, "object_id is required"),
        (e, "/paprl.v1.Environment/Leave", false, "unknown object", enc(LeaveRequest { object_id: 4242 }), Code::NotFound, "4242"),
        (e, "/paprl.v1.Environment/Heartbeat", false, "object 0", enc(HeartbeatRequest { object_id: 0, env_instance: String::new() }), Code::InvalidArgument, "object_id is required"),
        (e, "/paprl.v1.Environment/ListObjects", false, "a newer client's field", UNKNOWN_FIELD.to_vec(), ok, ""),
        (e, "/paprl.v1.Environment/GetScene", false, "a newer client's field", UNKNOWN_FIELD.to_vec(), ok, ""),
        (e, "/paprl.v1.Environment/RunEpisodes", true, "0 episodes", enc(RunEpisodesRequest { episodes: 0 }), Code::InvalidArgument, "episodes"),
        (e, "/paprl.v1.Environment/RunEpisodes", true, "4 billion episodes", enc(RunEpisodesRequest { episodes: u32::MAX }), Code::InvalidArgument, "allowed 1..="),
        (e, "/paprl.v1.Environment/WatchEpisodes", true, "a newer client's field", UNKNOWN_FIELD.to_vec(), ok, ""),
        (g, "/paprl.v1.ObjectAgent/Decide", false, "empty", Vec::new(), Code::FailedPrecondition, "object_id 0"),
        (g, "/paprl.v1.ObjectAgent/Decide", false, "4 values", decide(&|p| p.truncate(4)), Code::InvalidArgument, "pre_state has 4 values; expected 9"),
        (g, "/paprl.v1.ObjectAgent/Decide", false, "infinite speed", decide(&|p| p[2] = f64::INFINITY), Code::InvalidArgument, "pre_state[2] = inf is not finite"),
        (g, "/paprl.v1.ObjectAgent/Decide", false, "speed 1e308", decide(&|p| p[3] = 1e308), Code::InvalidArgument, "pre_state[3] (vy) = 1e308 is outside"),
        (g, "/paprl.v1.ObjectAgent/Decide", false, "negative mass", decide(&|p| p[8] = -1.0), Code::InvalidArgument, "(m) = -1 is outside [5, 25] kg"),
        (g, "/paprl.v1.ObjectAgent/EndEpisode", false, "reward 1.5", end(1.5, 1000), Code::InvalidArgument, "reward = 1.5 is outside [0, 1]"),
        (g, "/paprl.v1.ObjectAgent/EndEpisode", false, "no decision pending", end(0.5, 1000), Code::FailedPrecondition, "no pending decision"),
        (g, "/paprl.v1.ObjectAgent/Describe", false, "a newer client's field", UNKNOWN_FIELD.to_vec(), ok, ""),
        (g, "/paprl.v1.ObjectAgent/Removed", false, "another object", enc(RemovedRequest { object_id: id + 1, ..Default::default() }), Code::FailedPrecondition, "is not this agent's object"),
        (q, "/paprl.v1.ClassRegistry/ListClasses", false, "a newer client's field", UNKNOWN_FIELD.to_vec(), ok, ""),
        (q, "/paprl.v1.ClassRegistry/GetModel", false, "unknown class", get("wall", "reward", 0), Code::InvalidArgument, "unknown class"),
        (q, "/paprl.v1.ClassRegistry/GetModel", false, "unknown kind", get("arc-wall", "policy", 0), Code::InvalidArgument, "kind"),
        (q, "/paprl.v1.ClassRegistry/GetModel", false, "a version never stored", get("arc-wall", "reward", 99), Code::NotFound, ""),
        (q, "/paprl.v1.ClassRegistry/PutModel", false, "empty", Vec::new(), Code::InvalidArgument, "info is required"),
        (q, "/paprl.v1.ClassRegistry/PutModel", false, "2 MiB of metadata", put_meta("y".repeat(2 << 20)), Code::ResourceExhausted, "metadata_json"),
        (q, "/paprl.v1.ClassRegistry/PutModel", false, "weights that are no model", put_meta(r#"{"hidden": 16}"#.into()), Code::InvalidArgument, "weights"),
        (q, "/paprl.v1.ClassRegistry/WatchModels", true, "unknown class", enc(WatchModelsRequest { class_name: "wall".into() }), Code::InvalidArgument, "unknown class"),
    ];
    let refused_ends = table.iter().filter(|r| r.1.ends_with("/EndEpisode")).count() as u64;
    let mut methods: Vec<&str> = table.iter().map(|r| r.1).collect();
    methods.dedup();
    assert_eq!(methods.len(), 15, "every RPC of the three services has a row: {methods:?}");
    for (addr, path, streaming, what, body, code, says) in table {
        let got = if streaming { open(addr, path, body).await } else { call(addr, path, body).await };
        match got {
            Ok(_) => assert_eq!(code, ok, "{path}, {what}: accepted"),
            Err(s) => {
                assert_eq!(s.code(), code, "{path}, {what}: {s:?}");
                assert!(s.message().contains(says), "{path}, {what}: {:?} lacks {says:?}", s.message());
                // A refusal echoes at most a short piece of what it refuses.
                assert!(s.message().len() < 400, "{path}, {what}: a {}-byte message", s.message().len());
            }
        }
    }
    world.assert_serving().await;
    // The agent counts the EndEpisodes it refused (that is what the counter is for); nothing else moves.
    let mut want = before;
    want.2.2 += refused_ends;
    assert_eq!(world.snapshot().await, want, "a refused request changed state");
    world.stop().await;
}
