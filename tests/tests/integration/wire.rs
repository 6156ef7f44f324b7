//! Every RPC of the three services, at the wire: a table of bytes no generated client would send
//! — garbage, and a field 1 of the wrong wire type — sent to each method as a client built from
//! the protos alone (or a fuzzer) might. Each gets its exact status, the server stays SERVING,
//! and nothing it holds changes (the env's objects and episode index, the agent's counters, the
//! registry's versions).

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

async fn call(addr: &str, path: &'static str, body: Vec<u8>) -> Result<Vec<u8>, tonic::Status> {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    let mut grpc = tonic::client::Grpc::new(ch);
    grpc.ready().await.unwrap();
    let req = with_metadata(body, &[("x-paprl-object-secret", SECRET), ("authorization", "Bearer wrong")]);
    grpc.unary(req, http::uri::PathAndQuery::from_static(path), Raw).await.map(|r| r.into_inner())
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
    let store = tempfile::tempdir().unwrap();
    let reg = InProcessRegistry::start(&["--store", store.path().to_str().unwrap()]).await;
    let env = InProcessEnv::start(&["--scene", "single-rotating"]).await;
    let agent =
        InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--object-secret", SECRET]).await;
    let mut c = env.client().await;
    wait_objects(&mut c, 1).await;
    run_episodes(&mut c, 5).await;
    let mut a = agent.client().await;
    let mut r = class_registry_client::ClassRegistryClient::connect(format!("http://{}", reg.addr)).await.unwrap();
    let snapshot =
        async |c: &mut environment_client::EnvironmentClient<tonic::transport::Channel>,
               a: &mut object_agent_client::ObjectAgentClient<tonic::transport::Channel>,
               r: &mut class_registry_client::ClassRegistryClient<tonic::transport::Channel>| {
            let objects = c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner();
            let next = c.get_scene(GetSceneRequest {}).await.unwrap().into_inner().next_episode;
            let d = a.describe(DescribeRequest {}).await.unwrap().into_inner();
            let classes = r.list_classes(ListClassesRequest {}).await.unwrap().into_inner();
            (objects, next, (d.decisions, d.episodes_ended, d.rejected_end_episodes), classes)
        };
    let before = snapshot(&mut c, &mut a, &mut r).await;

    // (server, method, wrong-type body when the method has a field 1).
    let (e, g, q) = (env.addr.as_str(), agent.addr.as_str(), reg.addr.as_str());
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
    for (addr, service) in [(e, "paprl.v1.Environment"), (g, "paprl.v1.ObjectAgent"), (q, "paprl.v1.ClassRegistry")] {
        launch::wait_healthy(addr, service, std::time::Duration::from_secs(5)).await.expect("still SERVING");
    }
    assert_eq!(snapshot(&mut c, &mut a, &mut r).await, before, "a malformed request changed state");
    agent.stop().await;
    env.stop().await;
    reg.stop().await;
}
