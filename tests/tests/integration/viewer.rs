//! The live viewer (`paprl-env --http`): its data (scene, SSE episodes with sampled frames), a
//! page that never reads never slowing the world (the stream is lossy and says so), and a real
//! browser — headless Chromium driven over the DevTools protocol — drawing a learning world,
//! then reconnecting by itself when the env is restarted on the same port.
//!
//! The browser test needs Chromium (`chromium`, `chromium-browser` or `google-chrome` on PATH, or
//! `PAPRL_CHROMIUM`); `.ci/run` installs Debian's `chromium` and sets `PAPRL_REQUIRE_BROWSER=1`,
//! so there it fails when the browser is missing; elsewhere it prints that it skipped, and why.
//! Its screenshot is saved under the target's test directory (`viewer.png`, path printed).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Parser;
use futures::{SinkExt, StreamExt};
use paprl_tests::*;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

/// Starts an env serving the viewer; returns it and the viewer's address.
async fn env_with_viewer(dir: &Path, http: &str, extra: &[&str]) -> (InProcessEnv, String) {
    let port_file = dir.join("http.port");
    let _ = std::fs::remove_file(&port_file);
    let pf = port_file.display().to_string();
    let mut flags = vec!["--scene", "single-rotating", "--http", http, "--http-port-file", pf.as_str()];
    flags.extend_from_slice(extra);
    let env = InProcessEnv::start(&flags).await;
    let addr = std::fs::read_to_string(&port_file).expect("the viewer's port file is written before serving");
    (env, addr)
}

/// One whole HTTP/1.0 GET (the server closes the connection at the end of the body).
async fn http_get(addr: &str, path: &str) -> (String, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    tokio::time::timeout(TIMEOUT, s.read_to_end(&mut buf)).await.expect("a whole answer in time").unwrap();
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP answer");
    (head.to_string(), body.to_string())
}

/// An HTTP/1.1 GET read to its Content-Length, or `None` if nothing whole came back (a server
/// still starting). Chromium's DevTools server keeps the connection open, so reading to the end
/// would wait.
async fn try_http_get(addr: &str, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(addr).await.ok()?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n");
    s.write_all(req.as_bytes()).await.ok()?;
    let mut buf = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let text = String::from_utf8_lossy(&buf).to_string();
        if let Some((head, body)) = text.split_once("\r\n\r\n") {
            let len = head
                .lines()
                .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().to_string()))
                .and_then(|v| v.parse::<usize>().ok())?;
            if body.len() >= len {
                return Some(body[..len].to_string());
            }
        }
        let mut chunk = vec![0u8; 1 << 16];
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, s.read(&mut chunk)).await {
            Ok(Ok(n)) if n > 0 => buf.extend_from_slice(&chunk[..n]),
            _ => return None,
        }
    }
}

/// The `episode` events in an SSE body read so far (a last, partial one is left out).
fn sse_episodes(body: &str) -> Vec<Value> {
    body.split("\n\n")
        .filter(|ev| ev.lines().any(|l| l == "event: episode"))
        .filter_map(|ev| ev.lines().find_map(|l| l.strip_prefix("data: ")))
        .filter_map(|d| serde_json::from_str(d).ok())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_serves_the_page_the_scene_and_episodes_with_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (env, http) = env_with_viewer(dir.path(), "127.0.0.1:0", &[]).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--method", "random"]).await;
    wait_objects(&mut env.client().await, 1).await;

    let (head, page) = http_get(&http, "/").await;
    assert!(head.starts_with("HTTP/1.0 200") || head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.to_ascii_lowercase().contains("content-type: text/html"), "{head}");
    assert!(page.contains("<canvas id=\"world\"") && page.contains("/viewer.js"));
    for asset in ["/viewer.js", "/viewer.css"] {
        let (head, body) = http_get(&http, asset).await;
        assert!(head.contains(" 200 ") && body.len() > 500, "{asset}: {head}");
    }
    let (_, scene) = http_get(&http, "/scene.json").await;
    let scene: Value = serde_json::from_str(&scene).unwrap();
    assert_eq!(scene["name"], "single-rotating");
    assert_eq!(scene["slots"].as_array().unwrap().len(), 1);
    assert_eq!(scene["objects"][0]["class"], "rotating-wall");

    // Episodes run by RunEpisodes reach an open event stream, with frames in world coordinates.
    let mut events = TcpStream::connect(&http).await.unwrap();
    events.write_all(b"GET /events HTTP/1.0\r\nAccept: text/event-stream\r\n\r\n").await.unwrap();
    let results = run_episodes(&mut env.client().await, 3).await;
    let mut body = String::new();
    let started = Instant::now();
    while sse_episodes(&body).len() < 3 {
        assert!(started.elapsed() < TIMEOUT, "3 episode events did not arrive: {body:.2000}");
        let mut buf = vec![0u8; 1 << 16];
        let n = tokio::time::timeout(TIMEOUT, events.read(&mut buf)).await.unwrap().unwrap();
        assert!(n > 0, "the event stream ended");
        body.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(body.contains("retry: 1000"), "the stream tells the page how soon to reconnect");
    let got = sse_episodes(&body);
    // Every result arrives; trajectories at most every 200 ms per page, so the first has one.
    assert!(!got[0]["frames"].as_array().unwrap().is_empty(), "the first episode comes with its trajectory");
    for (ev, r) in got.iter().zip(&results) {
        assert_eq!(ev["episode"].as_u64(), Some(r.episode));
        assert_eq!(ev["reward"].as_f64(), Some(r.reward));
        assert_eq!(ev["steps"].as_u64(), Some(u64::from(r.steps)));
        let frames = ev["frames"].as_array().unwrap();
        if frames.is_empty() {
            continue;
        }
        // 30 samples per simulated second at 60 steps per second: every 2nd step, plus the last.
        assert!(frames.len() >= (r.steps as usize) / 2, "{} frames for {} steps", frames.len(), r.steps);
        assert_eq!(frames.last().unwrap()["step"].as_u64(), Some(u64::from(r.steps)));
        let [x, y] = [&frames[0]["ball"][0], &frames[0]["ball"][1]].map(|v| v.as_f64().unwrap());
        assert!((0.0..=20.0).contains(&x) && (0.0..=20.0).contains(&y), "the ball starts inside the world");
        assert_eq!(ev["objects"][0]["slot"].as_u64(), Some(0));
    }

    // `paprl record --from` turns the next live episodes into an animated SVG.
    let out = dir.path().join("live.svg");
    let cli = paprl::Cli::try_parse_from([
        "paprl",
        "record",
        "--from",
        http.as_str(),
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let paprl::Cmd::Record(args) = cli.cmd else { panic!("not the record command") };
    let recording = tokio::spawn(paprl::record::run(args));
    let mut env_client = env.client().await;
    let mut more = 0;
    while !recording.is_finished() {
        assert!(more < 50, "the recording did not finish after {more} more episodes");
        run_episodes(&mut env_client, 1).await;
        more += 1;
        tokio::time::sleep(Duration::from_millis(50)).await; // let the recorder connect and read
    }
    recording.await.unwrap().expect("paprl record --from");
    let svg = std::fs::read_to_string(&out).unwrap();
    assert_eq!(svg.matches("<g visibility").count(), 2, "two episodes recorded");
    assert!(svg.contains("#1 rotating-wall"));
    agent.stop().await;
    env.stop().await;
}

/// `paprl demo --http` prints the viewer's URL, serves it, and keeps the world going after the
/// summary until ctrl-c (SIGINT), then stops every process it started.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demo_serves_the_viewer_until_ctrl_c() {
    use tokio::io::AsyncBufReadExt;
    let exe = env!("CARGO_BIN_EXE_paprl-under-test");
    let mut child = tokio::process::Command::new(exe)
        .args([
            "demo",
            "--scene",
            "single-rotating",
            "--episodes",
            "6",
            "--http",
            "127.0.0.1:0",
            "--http-pace-ms",
            "50",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let mut url = None;
    let started = Instant::now();
    while let Ok(Ok(Some(line))) = tokio::time::timeout(Duration::from_secs(120), lines.next_line()).await {
        if let Some(rest) = line.strip_prefix("viewer") {
            url = rest.split_whitespace().next().map(String::from);
        }
        if line.contains("ctrl-c stops it") {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(180), "the demo did not reach its lingering phase");
    }
    let url = url.expect("the demo printed the viewer's URL");
    let addr = url.trim_start_matches("http://").trim_end_matches('/').to_string();
    let (_, scene) = http_get(&addr, "/scene.json").await;
    let scene: Value = serde_json::from_str(&scene).unwrap();
    assert_eq!(scene["name"], "single-rotating");
    // The world goes on after the summary: its next episode index advances.
    let next = scene["next_episode"].as_u64().unwrap();
    eventually("the world to go on after the summary", TIMEOUT, || async {
        let (_, s) = http_get(&addr, "/scene.json").await;
        let s: Value = serde_json::from_str(&s).ok()?;
        (s["next_episode"].as_u64()? > next).then_some(())
    })
    .await;
    let pid = nix::unistd::Pid::from_raw(child.id().unwrap() as i32);
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT).unwrap();
    let status = tokio::time::timeout(Duration::from_secs(60), child.wait()).await.expect("the demo stops").unwrap();
    assert!(status.success(), "{status}");
    // Its processes are gone: the viewer's port refuses connections.
    eventually("the demo's env to be gone", TIMEOUT, || async {
        TcpStream::connect(&addr).await.is_err().then_some(())
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_page_that_never_reads_never_slows_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let (env, http) = env_with_viewer(dir.path(), "127.0.0.1:0", &["--watch-buffer", "8"]).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--method", "random"]).await;
    wait_objects(&mut env.client().await, 1).await;
    // A page that connects and then reads nothing: a tiny receive window, soon full.
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let mut stalled = socket.connect(http.parse().unwrap()).await.unwrap();
    // Every trajectory (as a recorder asks): events of kilobytes, so the page's backlog outgrows
    // the kernel's and the server's buffers within the run.
    stalled.write_all(b"GET /events?trajectories=all HTTP/1.0\r\nAccept: text/event-stream\r\n\r\n").await.unwrap();
    // The world runs all its episodes regardless (bounded by the test's deadline, not timed).
    const N: u32 = 1500;
    let results = tokio::time::timeout(Duration::from_secs(300), run_episodes(&mut env.client().await, N))
        .await
        .expect("the world ran its episodes while a page was stalled");
    assert_eq!(results.len(), N as usize);
    // Now the page reads: it missed episodes, and the stream said how many. Megabytes arrive
    // in reads of a few KiB (the small receive window), so each complete event is parsed once
    // as it arrives: re-parsing the whole body after every read was quadratic and, on a loaded
    // 2-core machine, outlasted the deadline before the gap arrived.
    let (mut pending, mut evs) = (Vec::<u8>::new(), Vec::<Value>::new());
    let started = Instant::now();
    let mut buf = vec![0u8; 1 << 16];
    while !evs.iter().any(|e| e["dropped"].as_u64().unwrap_or(0) > 0) && started.elapsed() < 4 * TIMEOUT {
        // A generous wait per read: on a loaded machine the server's writer may be starved
        // for seconds, and ending the loop early reads as "nothing was dropped".
        match tokio::time::timeout(Duration::from_secs(30), stalled.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => pending.extend_from_slice(&buf[..n]),
            _ => break,
        }
        if let Some(end) = pending.windows(2).rposition(|w| w == b"\n\n") {
            let complete: Vec<u8> = pending.drain(..end + 2).collect();
            evs.extend(sse_episodes(&String::from_utf8_lossy(&complete)));
        }
    }
    let dropped: u64 = evs.iter().map(|e| e["dropped"].as_u64().unwrap_or(0)).sum();
    assert!(dropped > 0, "a stalled page should have missed episodes ({} events read)", evs.len());
    assert!(evs.len() < N as usize);
    eprintln!("stalled page: {} episode events read before the first gap of {dropped}", evs.len());
    agent.stop().await;
    // The page still reads nothing: the env stops anyway (its viewer waits a grace period).
    env.stop().await;
    drop(stalled);
}

/// `paprl record` in this process: deterministic, well formed, and with the oracle's actions it
/// records exactly the episode the oracle found.
#[test]
fn recordings_are_deterministic_and_well_formed() {
    use paprl_lab::record;
    let spec = paprl_env::scene::builtin("single-rotating").unwrap();
    let a = record::in_process(&spec, record::Actions::Random, 3, 0, 2, 100, 2);
    let b = record::in_process(&spec, record::Actions::Random, 3, 0, 2, 100, 2);
    let sa = record::render(&record::drawing_of(&spec), &a, "random", 320, 1.0);
    assert_eq!(sa, record::render(&record::drawing_of(&spec), &b, "random", 320, 1.0), "same flags, same file");
    assert!(sa.starts_with("<svg") && sa.trim_end().ends_with("</svg>"));
    assert_eq!(sa.matches("<g visibility").count(), 2, "one group per episode");
    assert_eq!(sa.matches("<circle").count(), 2);
    // Every animation's values and keyTimes pair up.
    for anim in sa.split("<animate").skip(1) {
        let field = |name: &str| anim.split(&format!("{name}=\"")).nth(1).unwrap().split('"').next().unwrap();
        assert_eq!(field("values").split(';').count(), field("keyTimes").split(';').count(), "{anim:.200}");
    }
    // With the oracle's actions, the recorded episode is the one the oracle found.
    let o = record::in_process(&spec, record::Actions::Oracle, 3, 0, 2, 200, 2);
    let template = paprl_env::template::Template::new(&spec, &[0]);
    for rec in &o {
        let draw = paprl_env::ball::BallDraw::for_episode(&spec, 3, rec.episode);
        let found = paprl_env::oracle::search(
            &template,
            &draw,
            200,
            &mut paprl_core::seed::rng(3, paprl_core::seed::stream::ORACLE, rec.episode),
        );
        assert_eq!(rec.reward, found.reward, "episode {}", rec.episode);
    }
}

/// The animation the README embeds is exactly what the command under it writes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_recording_is_what_its_command_writes() {
    let committed = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/media/two-rotating-oracle.svg");
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md")).unwrap();
    let command = "record --scene two-rotating --policy oracle\n--episodes 3 --speed 1.5 --out docs/media/two-rotating-oracle.svg";
    assert!(readme.contains(command), "the README shows another command than this test runs");
    let mut argv = vec!["paprl"];
    argv.extend(command.split_whitespace());
    let paprl::Cmd::Record(args) = paprl::Cli::try_parse_from(argv).unwrap().cmd else { panic!("not record") };
    let (svg, _) = paprl::record::make(&args).await.unwrap();
    assert!(
        svg == std::fs::read_to_string(committed).unwrap(),
        "docs/media/two-rotating-oracle.svg is stale: rerun the README's command"
    );
}

// ---------- the real browser ----------

fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("PAPRL_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome", "google-chrome-stable"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |d| d.join(name)))
        .find(|p| p.is_file())
}

/// A headless Chromium on a page, and its DevTools connection.
struct Browser {
    child: tokio::process::Child,
    ws: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>,
    next_id: u64,
    _profile: tempfile::TempDir,
}

impl Browser {
    async fn open(exe: &Path, url: &str) -> Browser {
        let profile = tempfile::tempdir().unwrap();
        let mut child = tokio::process::Command::new(exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--no-default-browser-check",
                "--remote-debugging-port=0",
                "--window-size=1280,900",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg(url)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .kill_on_drop(true)
            .spawn()
            .expect("chromium starts");
        // Chromium writes its DevTools port (and browser path) to the profile once it listens.
        let active = profile.path().join("DevToolsActivePort");
        let port = eventually("Chromium's DevToolsActivePort", Duration::from_secs(60), || async {
            let text = std::fs::read_to_string(&active).ok()?;
            text.lines().next()?.trim().parse::<u16>().ok()
        })
        .await;
        assert!(child.try_wait().unwrap().is_none(), "chromium exited");
        let devtools = format!("127.0.0.1:{port}");
        let page_ws = eventually("the page's DevTools target", Duration::from_secs(30), || async {
            let list = try_http_get(&devtools, "/json/list").await?;
            let targets: Value = serde_json::from_str(&list).ok()?;
            targets.as_array()?.iter().find(|t| t["type"] == "page")?["webSocketDebuggerUrl"].as_str().map(String::from)
        })
        .await;
        let (ws, _) = tokio_tungstenite::connect_async(page_ws.as_str()).await.expect("DevTools WebSocket");
        Browser { child, ws, next_id: 1, _profile: profile }
    }

    /// One DevTools command; its `result` (events in between are skipped).
    async fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next_id;
        self.next_id += 1;
        let msg = json!({ "id": id, "method": method, "params": params }).to_string();
        self.ws.send(Message::text(msg)).await.expect("DevTools send");
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let m = tokio::time::timeout(left, self.ws.next()).await.expect("DevTools answer in time");
            let Some(Ok(Message::Text(t))) = m else { continue };
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["id"].as_u64() == Some(id) {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// The page's `<body data-*>` state.
    async fn state(&mut self) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({ "expression": "JSON.stringify(document.body.dataset)", "returnByValue": true }),
            )
            .await;
        serde_json::from_str(r["result"]["value"].as_str().unwrap_or("{}")).unwrap_or(Value::Null)
    }

    async fn wait_state(&mut self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        let started = Instant::now();
        loop {
            let s = self.state().await;
            if ok(&s) {
                return s;
            }
            assert!(started.elapsed() < Duration::from_secs(90), "timed out waiting for {what}; page state {s}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    async fn screenshot(&mut self, path: &Path) {
        use base64::Engine;
        let r = self.call("Page.captureScreenshot", json!({ "format": "png" })).await;
        let png = base64::engine::general_purpose::STANDARD.decode(r["data"].as_str().unwrap()).unwrap();
        std::fs::write(path, png).unwrap();
    }
}

fn num(s: &Value, key: &str) -> i64 {
    s[key].as_str().and_then(|v| v.parse().ok()).unwrap_or(-1)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_browser_draws_a_learning_world_and_reconnects() {
    let Some(exe) = chromium() else {
        assert!(
            std::env::var_os("PAPRL_REQUIRE_BROWSER").is_none(),
            "Chromium is required here (PAPRL_REQUIRE_BROWSER)"
        );
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "a_real_browser_draws_a_learning_world_and_reconnects: SKIPPED: no chromium, chromium-browser \
             or google-chrome on PATH (apt-get install chromium, or set PAPRL_CHROMIUM; .ci/run does and \
             sets PAPRL_REQUIRE_BROWSER=1)"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let autorun = ["--autorun", "--episode-interval-ms", "100"];
    let (env, http) = env_with_viewer(dir.path(), "127.0.0.1:0", &autorun).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--method", "pap"]).await;
    let mut browser = Browser::open(&exe, &format!("http://{http}/")).await;
    let s =
        browser.wait_state("two episodes drawn", |s| num(s, "episodesDrawn") >= 2 && num(s, "chartPoints") >= 2).await;
    assert_eq!(s["connected"], "true", "{s}");
    let s = browser.wait_state("ink on the canvas", |s| s["canvasNonblank"] == "true").await;
    assert!(num(&s, "episode") >= 1, "data-episode advanced: {s}");
    assert_eq!(s["objects"], "1", "the object table lists the one object: {s}");
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer.png");
    browser.screenshot(&shot).await;
    eprintln!("viewer screenshot: {} (page state {s})", shot.display());
    assert!(std::fs::metadata(&shot).unwrap().len() > 5_000, "the screenshot is a real picture");

    // The env goes away and comes back on the same address: the page reconnects by itself.
    let drawn = num(&s, "episodesDrawn");
    agent.stop().await;
    env.stop().await;
    browser.wait_state("the page to notice the env is gone", |s| s["connected"] == "false").await;
    let (env, _) = env_with_viewer(dir.path(), &http, &autorun).await;
    let agent = InProcessAgent::start(&["--env", &env.addr, "--class", "rotating-wall", "--method", "pap"]).await;
    browser
        .wait_state("episodes of the restarted env drawn", |s| {
            s["connected"] == "true" && num(s, "episodesDrawn") >= drawn + 2
        })
        .await;
    let _ = browser.child.kill().await;
    agent.stop().await;
    env.stop().await;
}
