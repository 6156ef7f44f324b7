//! TLS end to end, with a CA made at test time (rcgen): the environment, an agent and the registry
//! serve TLS and verify one another against the CA; with mutual TLS only clients holding a
//! certificate from that CA get in; plaintext clients and clients trusting another CA do not.

use std::path::{Path, PathBuf};

use paprl_core::tls::TlsFlags;
use paprl_proto::v1::*;
use paprl_tests::*;
use rcgen::{BasicConstraints, CertificateParams, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose};

/// A CA and one certificate it signed, for `localhost` and `127.0.0.1`, good for serving and
/// for client authentication; PEM files in `dir`.
struct Pki {
    ca: PathBuf,
    cert: PathBuf,
    key: PathBuf,
}

fn make_pki(dir: &Path, name: &str) -> Pki {
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::DigitalSignature];
    let ca_key = KeyPair::generate().unwrap();
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let mut leaf = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
    leaf.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    let leaf_key = KeyPair::generate().unwrap();
    let cert = leaf.signed_by(&leaf_key, &issuer).unwrap();
    let p = |f: &str| dir.join(format!("{name}-{f}"));
    std::fs::write(p("ca.pem"), ca.pem()).unwrap();
    std::fs::write(p("cert.pem"), cert.pem()).unwrap();
    std::fs::write(p("key.pem"), leaf_key.serialize_pem()).unwrap();
    Pki { ca: p("ca.pem"), cert: p("cert.pem"), key: p("key.pem") }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

async fn client(
    addr: &str,
    tls: &TlsFlags,
) -> Result<environment_client::EnvironmentClient<tonic::transport::Channel>, String> {
    let ch = tls.endpoint(addr).map_err(|e| e.to_string())?.connect().await.map_err(|e| format!("{e:?}"))?;
    Ok(environment_client::EnvironmentClient::new(ch))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_world_over_mutual_tls_admits_only_holders_of_the_cas_certificates() {
    let dir = tempfile::tempdir().unwrap();
    let pki = make_pki(dir.path(), "world");
    let other = make_pki(dir.path(), "other");
    let tls_flags =
        ["--tls-cert", s(&pki.cert), "--tls-key", s(&pki.key), "--tls-ca", s(&pki.ca), "--tls-require-client-cert"];
    let store = dir.path().join("store");
    let mut reg_flags = vec!["--store", s(&store)];
    reg_flags.extend(tls_flags);
    let reg = InProcessRegistry::start(&reg_flags).await;
    let mut env_flags = vec!["--scene", "single-rotating", "--seed", "4"];
    env_flags.extend(tls_flags);
    let env = InProcessEnv::start(&env_flags).await;
    let mut agent_flags = vec!["--env", &env.addr, "--class", "rotating-wall", "--method", "pap", "--seed", "1"];
    agent_flags.extend([
        "--registry",
        &reg.addr,
        "--publish-after",
        "20",
        "--publish-every",
        "20",
        "--candidates",
        "500",
    ]);
    agent_flags.extend(tls_flags);
    let agent = InProcessAgent::start(&agent_flags).await;

    // The operator, holding a certificate of the CA.
    let ours = TlsFlags {
        tls_cert: Some(pki.cert.clone()),
        tls_key: Some(pki.key.clone()),
        tls_ca: Some(pki.ca.clone()),
        tls_require_client_cert: false,
    };
    let mut c = client(&env.addr, &ours).await.unwrap();
    let objs = eventually("the agent joined over TLS", TIMEOUT, || {
        let mut c = c.clone();
        async move {
            let o = c.list_objects(ListObjectsRequest {}).await.ok()?.into_inner().objects;
            (o.len() == 1).then_some(o)
        }
    })
    .await;
    assert!(objs[0].endpoint.starts_with("127.0.0.1:"));
    // The env dials the agent over TLS for every decision; the agent publishes over TLS.
    let results = run_episodes(&mut c, 40).await;
    assert!(results.iter().all(|r| r.objects.iter().all(|o| o.acted && !o.failed)), "{:?}", results[0]);
    let ch = ours.endpoint(&reg.addr).unwrap().connect().await.unwrap();
    let mut rc = class_registry_client::ClassRegistryClient::new(ch);
    eventually("a publication over TLS", TIMEOUT, || {
        let mut rc = rc.clone();
        async move {
            let req = GetModelRequest { class_name: "rotating-wall".into(), kind: "reward".into(), version: 0 };
            rc.get_model(req).await.ok()
        }
    })
    .await;
    let _ = &mut rc;

    // Plaintext gets nowhere.
    let plain = client(&env.addr, &TlsFlags::default()).await;
    if let Ok(mut p) = plain {
        assert!(p.list_objects(ListObjectsRequest {}).await.is_err(), "a plaintext client was served");
    }
    // TLS without a client certificate: the handshake (or the first call) is refused.
    let no_cert = TlsFlags { tls_ca: Some(pki.ca.clone()), ..Default::default() };
    if let Ok(mut p) = client(&env.addr, &no_cert).await {
        assert!(p.list_objects(ListObjectsRequest {}).await.is_err(), "a client without a certificate was served");
    }
    // A client that trusts another CA does not accept the env's certificate.
    let wrong_ca = TlsFlags { tls_ca: Some(other.ca.clone()), ..ours.clone() };
    if let Ok(mut p) = client(&env.addr, &wrong_ca).await {
        assert!(p.list_objects(ListObjectsRequest {}).await.is_err(), "a client trusting another CA was served");
    }
    // A certificate from another CA does not get in either.
    let foreign = TlsFlags {
        tls_cert: Some(other.cert.clone()),
        tls_key: Some(other.key.clone()),
        tls_ca: Some(pki.ca.clone()),
        tls_require_client_cert: false,
    };
    if let Ok(mut p) = client(&env.addr, &foreign).await {
        assert!(p.list_objects(ListObjectsRequest {}).await.is_err(), "a certificate of another CA was accepted");
    }
    // The world is unharmed.
    assert_eq!(c.list_objects(ListObjectsRequest {}).await.unwrap().into_inner().objects.len(), 1);

    agent.stop().await;
    env.stop().await;
    reg.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_certificate_file_is_named_at_start() {
    use clap::Parser;
    let argv = ["paprl-env", "--tls-cert", "/nonexistent/cert.pem", "--tls-key", "/nonexistent/key.pem"];
    let args = paprl_env::EnvArgs::try_parse_from(argv).unwrap();
    let scene = paprl_env::scene::builtin("single-rotating").unwrap();
    let (listener, _) = paprl_core::server::bind("127.0.0.1:0", None).await.unwrap();
    let e = paprl_env::run(listener, args, scene, std::future::pending()).await.unwrap_err();
    assert!(e.to_string().contains("--tls-cert /nonexistent/cert.pem"), "{e}");
}

/// `paprl health` as an image's HEALTHCHECK runs it: no address, the container's own
/// `PAPRL_LISTEN` and `PAPRL_TLS_*` in its environment. Exit status and output.
async fn health_check(vars: &[(&str, &str)], args: &[&str]) -> (bool, String) {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_paprl-under-test"));
    cmd.arg("health").args(args).args(["--timeout-ms", "20000"]);
    for k in ["PAPRL_TLS_CERT", "PAPRL_TLS_KEY", "PAPRL_TLS_CA", "PAPRL_TLS_REQUIRE_CLIENT_CERT", "PAPRL_TLS_DOMAIN"] {
        cmd.env_remove(k);
    }
    cmd.envs(vars.iter().copied());
    let out = tokio::task::spawn_blocking(move || cmd.output().expect("paprl health runs")).await.unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_image_health_check_speaks_the_servers_tls() {
    let dir = tempfile::tempdir().unwrap();
    let pki = make_pki(dir.path(), "health");
    let other = make_pki(dir.path(), "stranger");
    let env = InProcessEnv::start(&[
        "--scene",
        "single-rotating",
        "--tls-cert",
        s(&pki.cert),
        "--tls-key",
        s(&pki.key),
        "--tls-ca",
        s(&pki.ca),
        "--tls-require-client-cert",
    ])
    .await;
    // The port on an unspecified host, as a container's PAPRL_LISTEN is.
    let listen = env.addr.replace("127.0.0.1", "0.0.0.0");
    let tls = [
        ("PAPRL_LISTEN", listen.as_str()),
        ("PAPRL_TLS_CERT", s(&pki.cert)),
        ("PAPRL_TLS_KEY", s(&pki.key)),
        ("PAPRL_TLS_CA", s(&pki.ca)),
        ("PAPRL_TLS_REQUIRE_CLIENT_CERT", "true"),
    ];
    let (ok, out) = health_check(&tls, &[]).await;
    assert!(ok && out.contains("SERVING"), "{out}");
    let (ok, out) = health_check(&tls, &["--service", "paprl.v1.Environment"]).await;
    assert!(ok && out.contains("SERVING"), "{out}");

    // The name to verify, when it is not the host dialed: one the certificate carries passes,
    // another fails.
    let named = |domain: &'static str| {
        let mut v = tls.to_vec();
        v.push(("PAPRL_TLS_DOMAIN", domain));
        v
    };
    let (ok, out) = health_check(&named("localhost"), &[]).await;
    assert!(ok, "{out}");
    let (ok, out) = health_check(&named("env.example"), &[]).await;
    assert!(!ok && out.contains(&env.addr), "a certificate without the name passed: {out}");

    // Plaintext, trusting another CA, or without a client certificate: unhealthy, not a hang.
    let (ok, out) = health_check(&[("PAPRL_LISTEN", &listen)], &[]).await;
    assert!(!ok && out.contains(&env.addr), "plaintext passed: {out}");
    let (ok, out) = health_check(&[("PAPRL_LISTEN", &listen), ("PAPRL_TLS_CA", s(&other.ca))], &[]).await;
    assert!(!ok && out.contains(&env.addr), "another CA passed: {out}");
    let (ok, out) = health_check(&[("PAPRL_LISTEN", &listen), ("PAPRL_TLS_CA", s(&pki.ca))], &[]).await;
    assert!(!ok && out.contains(&env.addr), "no client certificate passed: {out}");
    env.stop().await;
}
