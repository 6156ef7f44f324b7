//! The live viewer: with `--http HOST:PORT` the env also serves a web page that draws its world
//! and episodes, and the data the page draws from. Plain HTML, JS and CSS embedded in the binary
//! (no front-end build). The data comes from the same publication `WatchEpisodes` reads
//! ([`World::watch`]) and is just as lossy: a page that reads slowly misses episodes (each
//! event says how many, `dropped`) and never slows the world. Trajectories go to one page at
//! most every [`MIN_TRAJECTORY_INTERVAL`]; the results of the episodes between come without.
//!
//! | route | what |
//! | --- | --- |
//! | `GET /` | the page (`/viewer.js`, `/viewer.css`) |
//! | `GET /scene.json` | the scene, its slots and who is in them now ([`SceneView`]) |
//! | `GET /events` | Server-Sent Events: `episode` ([`EpisodeView`]) for every episode; trajectories at most every [`MIN_TRAJECTORY_INTERVAL`], or all of them with `?trajectories=all` |
//! | `GET /healthz` | `ok` |

use std::convert::Infallible;
use std::future::IntoFuture;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::http::header;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Json};
use axum::routing::get;
use futures::Stream;
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::physics::DT_S;
use crate::scene::SceneSpec;
use crate::world::{Published, World};

const PAGE: &str = include_str!("viewer/index.html");
const SCRIPT: &str = include_str!("viewer/viewer.js");
const STYLE: &str = include_str!("viewer/viewer.css");

/// How often the page's connection carries a comment when no episode comes, so proxies and the
/// browser keep it open.
const KEEP_ALIVE: Duration = Duration::from_secs(10);
/// Least time between two episodes whose trajectories one page is sent; the episodes between
/// come without frames (their results still count in the chart).
pub const MIN_TRAJECTORY_INTERVAL: Duration = Duration::from_millis(200);
/// How long a page waits before reconnecting after the env went away (the SSE `retry` field).
const RECONNECT_MS: u64 = 1000;

/// Physics steps between two recorded frames for a sampling rate in frames per simulated
/// second (at least one step; the physics runs at 60 steps per second).
pub fn frame_every(sample_hz: f64) -> u32 {
    let steps_per_s = 1.0 / DT_S;
    (steps_per_s / sample_hz.clamp(1.0, steps_per_s)).round().max(1.0) as u32
}

/// The scene as `/scene.json` gives it (and `paprl record` reads it).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneView {
    pub name: String,
    pub width: f64,
    pub height: f64,
    pub ball_radius: f64,
    pub wall_thickness: f64,
    pub basket: [f64; 4],
    /// Spawn region `[x0, x1, y0, y1]`.
    pub spawn: [f64; 4],
    pub statics: Vec<[f64; 4]>,
    pub slots: Vec<SlotView>,
    /// Who is joined now (empty for a scene drawn without a world).
    #[serde(default)]
    pub objects: Vec<ObjectView>,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub next_episode: u64,
    /// Seconds of simulated time per physics step.
    pub step_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SlotView {
    pub slot: u32,
    pub class: String,
    pub x: f64,
    pub y: f64,
    /// Rotating wall: length; arc wall: radius (metres).
    pub size: f64,
    pub default_action: Vec<f64>,
    /// 0 when empty.
    #[serde(default)]
    pub object_id: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectView {
    pub id: u64,
    pub class: String,
    pub slot: u32,
    pub state: String,
    pub method: String,
    pub model_in_use: String,
    pub trust_factor: f64,
    pub decisions: u64,
}

/// One `episode` event (and what `paprl record` draws).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeView {
    pub episode: u64,
    pub reward: f64,
    pub in_basket: bool,
    pub outcome: String,
    pub steps: u32,
    /// Episodes this page missed since its previous event (it read too slowly).
    #[serde(default)]
    pub dropped: u64,
    pub objects: Vec<EpisodeObject>,
    #[serde(default)]
    pub removed: Vec<u64>,
    /// Seconds of simulated time per physics step (frames carry their step index).
    pub step_s: f64,
    pub frames: Vec<crate::episode::Frame>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeObject {
    pub id: u64,
    pub class: String,
    pub slot: u32,
    #[serde(default)]
    pub triggered: bool,
    #[serde(default)]
    pub acted: bool,
    #[serde(default)]
    pub failed: bool,
    #[serde(default)]
    pub action: Vec<f64>,
    #[serde(default)]
    pub model_in_use: String,
    #[serde(default)]
    pub trust_factor: f64,
}

/// A scene with no world around it: every slot empty, nobody joined.
pub fn spec_view(s: &SceneSpec) -> SceneView {
    SceneView {
        name: s.name.clone(),
        width: s.width,
        height: s.height,
        ball_radius: s.ball_radius,
        wall_thickness: s.wall_thickness,
        basket: [s.basket.x0, s.basket.x1, s.basket.y0, s.basket.y1],
        spawn: [s.spawn.x[0], s.spawn.x[1], s.spawn.y[0], s.spawn.y[1]],
        statics: s.statics.iter().map(|g| [g.a[0], g.a[1], g.b[0], g.b[1]]).collect(),
        slots: s
            .slots
            .iter()
            .enumerate()
            .map(|(i, sl)| SlotView {
                slot: i as u32,
                class: sl.class.as_str().into(),
                x: sl.x,
                y: sl.y,
                size: sl.size,
                default_action: sl.default_action(),
                object_id: 0,
            })
            .collect(),
        objects: Vec::new(),
        seed: 0,
        next_episode: 0,
        step_s: DT_S,
    }
}

/// The scene of a running world: its slots' occupants and who is joined now.
pub fn scene_view(world: &World) -> SceneView {
    let mut v = spec_view(world.scene());
    for (view, slot) in v.slots.iter_mut().zip(world.slots()) {
        view.object_id = slot.object_id;
    }
    v.objects = world
        .list_objects()
        .into_iter()
        .map(|o| ObjectView {
            id: o.object_id,
            class: o.class_name,
            slot: o.slot,
            state: o.state,
            method: o.method,
            model_in_use: o.model_in_use,
            trust_factor: o.trust_factor,
            decisions: o.decisions,
        })
        .collect();
    v.seed = world.config().seed;
    v.next_episode = world.next_episode();
    v
}

/// The view of one published episode.
pub fn episode_view(p: &Published, dropped: u64) -> EpisodeView {
    let r = &p.result;
    EpisodeView {
        episode: r.episode,
        reward: r.reward,
        in_basket: r.in_basket,
        outcome: r.outcome.clone(),
        steps: r.steps,
        dropped,
        objects: r
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| EpisodeObject {
                id: o.object_id,
                class: o.class_name.clone(),
                slot: p.slots.get(i).copied().unwrap_or(0),
                triggered: o.triggered,
                acted: o.acted,
                failed: o.failed,
                action: o.action.clone(),
                model_in_use: o.model_in_use.clone(),
                trust_factor: o.trust_factor,
            })
            .collect(),
        removed: r.removed.clone(),
        step_s: DT_S,
        frames: p.frames.as_ref().map(|f| f.frames.clone()).unwrap_or_default(),
    }
}

fn events(
    world: Arc<World>,
    shutdown: CancellationToken,
    every_trajectory: bool,
) -> impl Stream<Item = Result<Event, Infallible>> {
    let first = Event::default().retry(Duration::from_millis(RECONNECT_MS)).comment("paprl viewer");
    // Every episode's result goes out (the chart needs them all), but its trajectory only if
    // the last one sent is old enough: a world running hundreds of episodes a second must not
    // flood the page with frames it could never replay. `?trajectories=all` (recorders) asks
    // for every one.
    let min_interval = if every_trajectory { Duration::ZERO } else { MIN_TRAJECTORY_INTERVAL };
    let mut last_frames: Option<std::time::Instant> = None;
    let episodes = futures::StreamExt::map(world.watch(shutdown), move |(p, dropped)| {
        let mut view = episode_view(&p, dropped);
        let now = std::time::Instant::now();
        if last_frames.is_some_and(|t| now.duration_since(t) < min_interval) {
            view.frames.clear();
        } else if !view.frames.is_empty() {
            last_frames = Some(now);
        }
        // Plain data of numbers and strings: serialising cannot fail.
        let json = serde_json::to_string(&view).unwrap_or_else(|_| "{}".into());
        Ok(Event::default().event("episode").data(json))
    });
    futures::StreamExt::chain(futures::stream::once(async { Ok(first) }), episodes)
}

#[derive(Clone)]
struct AppState {
    world: Arc<World>,
    shutdown: CancellationToken,
}

fn app(world: Arc<World>, shutdown: CancellationToken) -> Router {
    let static_file = |body: &'static str, kind: &'static str| {
        move || async move { ([(header::CONTENT_TYPE, kind), (header::CACHE_CONTROL, "no-cache")], body) }
    };
    Router::new()
        .route("/", get(static_file(PAGE, "text/html; charset=utf-8")))
        .route("/viewer.js", get(static_file(SCRIPT, "text/javascript; charset=utf-8")))
        .route("/viewer.css", get(static_file(STYLE, "text/css; charset=utf-8")))
        .route("/healthz", get(|| async { "ok" }))
        .route(
            "/scene.json",
            get(|State(s): State<AppState>| async move {
                ([(header::CACHE_CONTROL, "no-cache")], Json(scene_view(&s.world))).into_response()
            }),
        )
        .route(
            "/events",
            get(|State(s): State<AppState>, uri: axum::http::Uri| async move {
                let all = uri.query().is_some_and(|q| q.split('&').any(|kv| kv == "trajectories=all"));
                Sse::new(events(s.world, s.shutdown, all)).keep_alive(KeepAlive::new().interval(KEEP_ALIVE))
            }),
        )
        .with_state(AppState { world, shutdown })
}

/// How long open pages get to finish when the env stops.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// Serves the viewer on `listener` until `shutdown` is cancelled (open event streams end then).
/// A page that stopped reading would hold a graceful shutdown forever (its last bytes never
/// leave), so after [`SHUTDOWN_GRACE`] the server stops waiting; such a connection closes when
/// the process ends or its reader goes.
pub async fn serve(listener: TcpListener, world: Arc<World>, shutdown: CancellationToken) -> std::io::Result<()> {
    let stop = shutdown.clone();
    let server = axum::serve(listener, app(world, shutdown.clone()))
        .with_graceful_shutdown(async move { stop.cancelled().await })
        .into_future();
    tokio::select! {
        r = server => r,
        _ = async {
            shutdown.cancelled().await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        } => {
            tracing::info!(grace = ?SHUTDOWN_GRACE, "viewer: stopped waiting for pages that do not read");
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_rate_to_steps() {
        assert_eq!(frame_every(30.0), 2);
        assert_eq!(frame_every(60.0), 1);
        assert_eq!(frame_every(1000.0), 1);
        assert_eq!(frame_every(0.0), 60);
        assert_eq!(frame_every(10.0), 6);
    }
}
