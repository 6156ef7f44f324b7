//! Episodes drawn as an animated SVG (SMIL animation: it plays in browsers, in `<img>` tags and
//! on GitHub, with no script): episodes of a scene run here with random, oracle or default
//! actions (deterministic), or read from a running env's live viewer (its `/scene.json` and its
//! Server-Sent Events, read with a minimal HTTP/1.0 client), and the renderer. `paprl record`
//! parses its flags and calls this.

use std::fmt::Write as _;
use std::time::Duration;

use clap::ValueEnum;
use paprl_core::seed;
use paprl_env::ball::BallDraw;
use paprl_env::episode::run_episode_with_frames;
use paprl_env::scene::SceneSpec;
use paprl_env::template::Template;
use paprl_env::viewer::EpisodeObject;
use rapier2d::prelude::PhysicsPipeline;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::error::LabError;

fn rec(m: String) -> LabError {
    LabError::Record(m)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Actions {
    /// Uniformly random actions.
    Random,
    /// The oracle's actions: the best found with the true simulator (--oracle-budget).
    Oracle,
    /// No object acts: every one keeps its slot's default attributes.
    Defaults,
}

/// A scene to draw: what the viewer's `/scene.json` gives.
pub type SceneDrawing = paprl_env::viewer::SceneView;
/// An episode to draw: what the viewer's `episode` event gives.
pub type EpisodeDrawing = paprl_env::viewer::EpisodeView;

pub fn drawing_of(s: &SceneSpec) -> SceneDrawing {
    paprl_env::viewer::spec_view(s)
}

/// Runs episodes of `scene` with every slot filled (objects numbered from 1 by slot).
pub fn in_process(
    scene: &SceneSpec,
    actions: Actions,
    world_seed: u64,
    first: u64,
    n: u32,
    oracle_budget: usize,
    every: u32,
) -> Vec<EpisodeDrawing> {
    let slots: Vec<usize> = (0..scene.slots.len()).collect();
    let template = Template::new(scene, &slots);
    let mut pipeline = PhysicsPipeline::new();
    (first..first + u64::from(n))
        .map(|e| {
            let draw = BallDraw::for_episode(scene, world_seed, e);
            let oracle = (actions == Actions::Oracle).then(|| {
                let mut rng = seed::rng(world_seed, seed::stream::ORACLE, e);
                paprl_env::oracle::search(&template, &draw, oracle_budget, &mut rng)
            });
            let mut rng = seed::rng(world_seed, seed::stream::AGENT_POLICY, e);
            // The same episode driver as the probes and the references run.
            let (outcome, frames) =
                run_episode_with_frames(&template, &draw, &mut pipeline, every, |index, _| match (&oracle, actions) {
                    (Some(found), _) => found.actions[index].clone(),
                    (None, Actions::Random) => Some(template.objects[index].class.action_box().sample(&mut rng)),
                    _ => None,
                });
            EpisodeDrawing {
                episode: e,
                reward: outcome.reward,
                in_basket: outcome.in_basket(),
                outcome: outcome.termination.as_str().into(),
                steps: outcome.steps,
                dropped: 0,
                objects: template
                    .objects
                    .iter()
                    .zip(&outcome.interactions)
                    .enumerate()
                    .map(|(k, (o, it))| EpisodeObject {
                        id: k as u64 + 1,
                        class: o.class.as_str().into(),
                        slot: o.slot as u32,
                        triggered: it.triggered,
                        acted: it.action.is_some(),
                        failed: false,
                        action: it.action.clone().unwrap_or_default(),
                        model_in_use: format!("{actions:?}").to_lowercase(),
                        trust_factor: 0.0,
                    })
                    .collect(),
                removed: Vec::new(),
                step_s: paprl_env::physics::DT_S,
                frames: frames.frames,
            }
        })
        .collect()
}

/// How long the viewer may take to answer, and to deliver the episodes asked for.
const FETCH_TIMEOUT: Duration = Duration::from_secs(10);
const EPISODES_TIMEOUT: Duration = Duration::from_secs(300);

/// The scene and the next `n` episodes of a running env's viewer (consecutive unless this
/// reader falls behind the world).
pub async fn from_viewer(addr: &str, n: u32) -> Result<(SceneDrawing, Vec<EpisodeDrawing>), LabError> {
    let addr = addr.trim_start_matches("http://").trim_end_matches('/');
    let body = http_get(addr, "/scene.json").await?;
    let scene: SceneDrawing = serde_json::from_str(&body).map_err(|e| rec(format!("{addr}/scene.json: {e}")))?;
    let what = format!("http://{addr}/events");
    let read = async {
        // Every trajectory: consecutive episodes, not the viewer's sample of them.
        let mut s = connect(addr, "/events?trajectories=all").await?;
        let (mut text, mut episodes) = (String::new(), Vec::new());
        let mut chunk = vec![0u8; 1 << 16];
        while episodes.len() < n as usize {
            let k = s.read(&mut chunk).await.map_err(|e| rec(format!("{what}: {e}")))?;
            if k == 0 {
                return Err(rec(format!("{what} ended after {} of {n} episodes", episodes.len())));
            }
            text.push_str(&String::from_utf8_lossy(&chunk[..k]));
            // Complete events end with a blank line; keep the rest for the next read.
            while let Some(end) = text.find("\n\n") {
                let event: String = text.drain(..end + 2).collect();
                let data = event.lines().find_map(|l| l.strip_prefix("data: "));
                if event.lines().any(|l| l == "event: episode")
                    && let Some(ep) = data.and_then(|d| serde_json::from_str::<EpisodeDrawing>(d).ok())
                    && !ep.frames.is_empty()
                {
                    episodes.push(ep);
                }
            }
        }
        episodes.truncate(n as usize);
        Ok::<_, LabError>(episodes)
    };
    let episodes = tokio::time::timeout(EPISODES_TIMEOUT, read)
        .await
        .map_err(|_| rec(format!("{what}: fewer than {n} episodes within {EPISODES_TIMEOUT:?}")))??;
    Ok((scene, episodes))
}

/// An HTTP/1.0 GET of the viewer, past its head (checked to be 200 OK); the rest is the body.
async fn connect(addr: &str, path: &str) -> Result<tokio::net::TcpStream, LabError> {
    let what = format!("http://{addr}{path}");
    let mut s = tokio::time::timeout(FETCH_TIMEOUT, tokio::net::TcpStream::connect(addr))
        .await
        .map_err(|_| rec(format!("{what}: no answer within {FETCH_TIMEOUT:?}")))?
        .map_err(|e| rec(format!("connecting to {addr} (is the env running with --http {addr}?): {e}")))?;
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").as_bytes())
        .await
        .map_err(|e| rec(format!("{what}: {e}")))?;
    // The head, byte by byte: what follows it belongs to the caller.
    let mut head = Vec::new();
    let mut b = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        let k = tokio::time::timeout(FETCH_TIMEOUT, s.read(&mut b))
            .await
            .map_err(|_| rec(format!("{what}: no answer within {FETCH_TIMEOUT:?}")))?
            .map_err(|e| rec(format!("{what}: {e}")))?;
        if k == 0 || head.len() > 16 << 10 {
            return Err(rec(format!("{what}: not an HTTP answer")));
        }
        head.push(b[0]);
    }
    let head = String::from_utf8_lossy(&head);
    if head.split_whitespace().nth(1).is_none_or(|c| c != "200") {
        return Err(rec(format!("{what}: {}", head.lines().next().unwrap_or(""))));
    }
    Ok(s)
}

/// A whole (small) body.
async fn http_get(addr: &str, path: &str) -> Result<String, LabError> {
    let mut s = connect(addr, path).await?;
    let mut body = Vec::new();
    tokio::time::timeout(FETCH_TIMEOUT, s.read_to_end(&mut body))
        .await
        .map_err(|_| rec(format!("http://{addr}{path}: no whole answer within {FETCH_TIMEOUT:?}")))?
        .map_err(|e| rec(format!("http://{addr}{path}: {e}")))?;
    Ok(String::from_utf8_lossy(&body).to_string())
}

/// Seconds an episode takes on screen.
pub fn duration_s(e: &EpisodeDrawing, speed: f64) -> f64 {
    let last = e.frames.last().map_or(0, |f| f.step);
    f64::from(last) * e.step_s / speed
}

/// Pause on each episode's last frame.
pub const HOLD_S: f64 = 0.8;
const HEADER_PX: f64 = 40.0;

/// The animated SVG: each episode in turn (its own time window of one loop over all), the ball
/// moving along its sampled trajectory with its trail, each object rotating as it did.
pub fn render(scene: &SceneDrawing, episodes: &[EpisodeDrawing], what: &str, width: u32, speed: f64) -> String {
    let w = f64::from(width);
    let k = w / scene.width;
    let h = scene.height * k + HEADER_PX;
    let px = |x: f64| x * k;
    let py = |y: f64| HEADER_PX + (scene.height - y) * k;
    let windows: Vec<(f64, f64)> = episodes
        .iter()
        .scan(0.0, |t, e| {
            let start = *t;
            *t += duration_s(e, speed) + HOLD_S;
            Some((start, *t))
        })
        .collect();
    let total = windows.last().map_or(1.0, |w| w.1).max(0.1);
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="#ffffff"/>
<rect x="0.5" y="{top:.1}" width="{bw:.1}" height="{bh:.1}" fill="none" stroke="#bbbbbb"/>
<text x="6" y="17" fill="#333333">PaPRL · {name} · {what}</text>
"##,
        top = HEADER_PX,
        bw = w - 1.0,
        bh = scene.height * k - 0.5,
        name = xml(&scene.name),
        what = xml(what),
    );
    let [bx0, bx1, by0, by1] = scene.basket;
    let _ = writeln!(
        s,
        r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#2e933c" fill-opacity="0.3" stroke="#2e933c"/>"##,
        px(bx0),
        py(by1),
        (bx1 - bx0) * k,
        (by1 - by0) * k
    );
    let [sx0, sx1, sy0, sy1] = scene.spawn;
    let _ = writeln!(
        s,
        r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#3d7dd8" stroke-dasharray="4 3"/>"##,
        px(sx0),
        py(sy1),
        ((sx1 - sx0) * k).max(2.0),
        ((sy1 - sy0) * k).max(2.0)
    );
    for [ax, ay, bx, by] in &scene.statics {
        let _ = writeln!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#555555" stroke-width="3"/>"##,
            px(*ax),
            py(*ay),
            px(*bx),
            py(*by)
        );
    }
    let stroke = (scene.wall_thickness * k * 2.0).max(2.0);
    for (e, &(t0, t1)) in episodes.iter().zip(&windows) {
        let (a, b) = (t0 / total, t1 / total);
        // Shown only during its window of the loop.
        let _ = writeln!(
            s,
            r#"<g visibility="hidden"><animate attributeName="visibility" calcMode="discrete" values="hidden;visible;hidden" keyTimes="0;{a:.5};{b:.5}" dur="{total:.3}s" repeatCount="indefinite"/>"#
        );
        let _ = writeln!(
            s,
            r##"<text x="6" y="33" fill="#333333">episode {} · {} · reward {:.3}</text>"##,
            e.episode,
            xml(&e.outcome),
            e.reward
        );
        // Key times of the frames inside the window (the first and last values held outside it).
        let times: Vec<f64> = e.frames.iter().map(|f| (t0 + f64::from(f.step) * e.step_s / speed) / total).collect();
        let key_times = |vals: &[String]| -> String {
            let mut kt = vec!["0".to_string()];
            kt.extend(times.iter().map(|t| format!("{t:.5}")));
            kt.push("1".into());
            let mut v = vec![vals[0].clone()];
            v.extend(vals.iter().cloned());
            v.push(vals[vals.len() - 1].clone());
            format!(r#"values="{}" keyTimes="{}""#, v.join(";"), kt.join(";"))
        };
        for (idx, o) in e.objects.iter().enumerate() {
            let Some(sl) = scene.slots.iter().find(|sl| sl.slot == o.slot) else { continue };
            let (cx, cy) = (px(sl.x), py(sl.y));
            let angles: Vec<f32> = e.frames.iter().map(|f| f.angles.get(idx).copied().unwrap_or(0.0)).collect();
            let deg = |a: f32| format!("{:.2} {cx:.1} {cy:.1}", -f64::from(a).to_degrees());
            let first = angles.first().copied().unwrap_or(0.0);
            let (colour, shape) = if o.class == "arc-wall" {
                let r = sl.size * k;
                (
                    "#7a4fbf",
                    format!(
                        r#"<path d="M {:.1} {cy:.1} A {r:.1} {r:.1} 0 0 0 {:.1} {cy:.1}" fill="none""#,
                        cx - r,
                        cx + r
                    ),
                )
            } else {
                let half = sl.size / 2.0 * k;
                ("#333333", format!(r#"<line x1="{:.1}" y1="{cy:.1}" x2="{:.1}" y2="{cy:.1}""#, cx - half, cx + half))
            };
            let _ = write!(
                s,
                r#"{shape} stroke="{colour}" stroke-width="{stroke:.1}" transform="rotate({})">"#,
                deg(first)
            );
            if angles.iter().any(|a| *a != first) {
                let vals: Vec<String> = angles.iter().map(|a| deg(*a)).collect();
                let _ = write!(
                    s,
                    r#"<animateTransform attributeName="transform" type="rotate" {} dur="{total:.3}s" repeatCount="indefinite"/>"#,
                    key_times(&vals)
                );
            }
            let closing = if o.class == "arc-wall" { "</path>" } else { "</line>" };
            let _ = writeln!(s, "{closing}");
            let _ = writeln!(
                s,
                r##"<text x="{:.1}" y="{:.1}" fill="#333333" font-size="10">#{} {}</text>"##,
                cx + 6.0,
                cy - 8.0,
                o.id,
                xml(&o.class)
            );
        }
        if e.frames.is_empty() {
            s.push_str("</g>\n");
            continue;
        }
        let points: Vec<String> = e
            .frames
            .iter()
            .map(|f| format!("{:.1},{:.1}", px(f64::from(f.ball[0])), py(f64::from(f.ball[1]))))
            .collect();
        let _ = writeln!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#d1495b" stroke-opacity="0.35" stroke-width="1.5"/>"##,
            points.join(" ")
        );
        let xs: Vec<String> = e.frames.iter().map(|f| format!("{:.1}", px(f64::from(f.ball[0])))).collect();
        let ys: Vec<String> = e.frames.iter().map(|f| format!("{:.1}", py(f64::from(f.ball[1])))).collect();
        let _ = writeln!(
            s,
            r##"<circle r="{:.1}" fill="#d1495b" cx="{}" cy="{}"><animate attributeName="cx" {} dur="{total:.3}s" repeatCount="indefinite"/><animate attributeName="cy" {} dur="{total:.3}s" repeatCount="indefinite"/></circle>"##,
            (scene.ball_radius * k).max(3.0),
            xs[0],
            ys[0],
            key_times(&xs),
            key_times(&ys)
        );
        s.push_str("</g>\n");
    }
    s.push_str("</svg>\n");
    s
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}
