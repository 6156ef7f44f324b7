//! An agent's membership of its environment: joining with backoff (the schema check, the
//! object secret), heartbeats within the lease, leaving, and what the agent does when the
//! environment removes the object or restarts (exit, or join again).

use std::sync::Arc;
use std::time::Duration;

use paprl_core::auth;
use paprl_core::server::Secret;
use paprl_proto::v1::environment_client::EnvironmentClient;
use paprl_proto::v1::{HeartbeatRequest, JoinRequest, JoinResponse, LeaveRequest, Membership, Vec2};
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

use crate::agent::AgentHandle;
use crate::args::AgentArgs;
use crate::error::AgentError;
use crate::service::SecretSlot;

/// A lazily connected channel to the environment (no I/O here: the dialer holds the TLS files,
/// read once at start, so a new channel after every failure costs nothing).
fn env_channel(env: &str, dialer: &paprl_core::tls::Dialer) -> Result<Channel, AgentError> {
    Ok(dialer
        .endpoint(env)
        .map_err(|e| AgentError::Config(format!("--env: {e}")))?
        .connect_timeout(Duration::from_secs(2))
        .tcp_nodelay(true)
        .connect_lazy())
}

fn with_token<T>(msg: T, token: Option<&Secret>, secret: Option<&Secret>) -> Result<tonic::Request<T>, tonic::Status> {
    let mut r = tonic::Request::new(msg);
    r.set_timeout(Duration::from_secs(10));
    if let Some(t) = token {
        auth::set_bearer(r.metadata_mut(), t)?;
    }
    if let Some(s) = secret {
        auth::set_object_secret(r.metadata_mut(), s)?;
    }
    Ok(r)
}

async fn join_once(
    args: &AgentArgs,
    env: &Channel,
    advertise: &str,
    secret: &Secret,
) -> Result<JoinResponse, tonic::Status> {
    let req = JoinRequest {
        class_name: args.class.as_str().into(),
        position: args.at.map(|(x, y)| Vec2 { x, y }),
        endpoint: advertise.to_string(),
        schema: Some(paprl_core::features::schema()),
        method: args.method.as_str().into(),
        object_secret: secret.expose().to_string(),
    };
    let mut client = EnvironmentClient::new(env.clone());
    let call = client.join(with_token(req, args.env_token.as_ref(), None)?);
    // The deadline is enforced here: `grpc-timeout` only asks the server to keep it, and a call
    // queued on a connection that died mid-restart would otherwise wait forever.
    match tokio::time::timeout(JOIN_DEADLINE, call).await {
        Ok(r) => Ok(r?.into_inner()),
        Err(_) => Err(tonic::Status::deadline_exceeded(format!("no answer to Join within {JOIN_DEADLINE:?}"))),
    }
}

/// How long one `Join` may take, the environment's health check of this agent included.
const JOIN_DEADLINE: Duration = Duration::from_secs(10);

/// Joins with exponential backoff while the environment is unreachable; a refusal is final.
/// After a failed attempt the channel is replaced by a fresh one, so that no attempt inherits a
/// connection that broke while the environment restarted.
async fn join_with_backoff(
    args: &AgentArgs,
    env: &mut Channel,
    dialer: &paprl_core::tls::Dialer,
    advertise: &str,
    secret: &Secret,
    token: &CancellationToken,
) -> Result<JoinResponse, AgentError> {
    let fail = |m: String| Err(AgentError::Process(m));
    let started = std::time::Instant::now();
    let mut delay = Duration::from_millis(100);
    loop {
        match join_once(args, env, advertise, secret).await {
            Ok(joined) => return Ok(joined),
            // Transport failures, not the environment's answer (it never answers these itself).
            Err(s)
                if matches!(
                    s.code(),
                    tonic::Code::Unavailable
                        | tonic::Code::DeadlineExceeded
                        | tonic::Code::Unknown
                        | tonic::Code::Cancelled
                ) =>
            {
                tracing::info!(env = %args.env, error = %format!("{}: {}", s.code(), s.message()), retry_in = ?delay, "environment not reachable yet");
                *env = env_channel(&args.env, dialer)?;
            }
            Err(s) => return fail(format!("the environment refused Join: {}: {}", s.code(), s.message())),
        }
        if args.join_timeout_s > 0 && started.elapsed() > Duration::from_secs(args.join_timeout_s) {
            return fail(format!("could not reach the environment at {} within {} s", args.env, args.join_timeout_s));
        }
        tokio::select! {
            _ = token.cancelled() => return fail("stopped before joining".into()),
            _ = tokio::time::sleep(delay) => {}
        }
        delay = (delay * 2).min(Duration::from_secs(2));
    }
}

async fn leave(args: &AgentArgs, env: &Channel, object_id: u64, secret: &Secret) {
    let attempt = async {
        let r = with_token(LeaveRequest { object_id }, args.env_token.as_ref(), Some(secret)).ok()?;
        EnvironmentClient::new(env.clone()).leave(r).await.ok()
    };
    match tokio::time::timeout(Duration::from_secs(2), attempt).await {
        Ok(Some(_)) => tracing::info!(object_id, "left the environment"),
        _ => tracing::warn!(object_id, "could not tell the environment this object leaves"),
    }
}

/// Why an object stopped being a member.
enum Gone {
    /// This environment removed it (the reason is the environment's).
    Removed(String),
    /// The environment no longer knows it: it restarted.
    Restarted(String),
}

/// One heartbeat: `Ok(None)` while a member, `Ok(Some(..))` once not, `Err` when the
/// environment did not answer.
async fn heartbeat(env: &Channel, joined: &JoinResponse, secret: &Secret) -> Result<Option<Gone>, tonic::Status> {
    let req = HeartbeatRequest { object_id: joined.object_id, env_instance: joined.env_instance.clone() };
    let mut r = with_token(req, None, Some(secret))?;
    let deadline = Duration::from_millis(u64::from(joined.lease_ms).clamp(200, 2000));
    r.set_timeout(deadline);
    let mut client = EnvironmentClient::new(env.clone());
    let answer = tokio::time::timeout(deadline, client.heartbeat(r))
        .await
        .unwrap_or_else(|_| Err(tonic::Status::deadline_exceeded("heartbeat not answered in time")));
    let resp = match answer {
        Ok(r) => r.into_inner(),
        // The environment holds another secret for this id: it is not our membership any more.
        Err(s) if s.code() == tonic::Code::Unauthenticated => {
            return Ok(Some(Gone::Restarted(s.message().to_string())));
        }
        Err(s) => return Err(s),
    };
    Ok(match resp.membership() {
        Membership::Active | Membership::Unspecified => None,
        Membership::Removed => Some(Gone::Removed(resp.reason)),
        Membership::Unknown => Some(Gone::Restarted(resp.reason)),
    })
}

pub(crate) async fn serve_membership(
    args: &AgentArgs,
    dialer: &paprl_core::tls::Dialer,
    advertise: &str,
    handle: &Arc<AgentHandle>,
    token: &CancellationToken,
    registry: Option<&crate::registry_client::Registry>,
    secret_slot: &SecretSlot,
) -> Result<(), AgentError> {
    let mut env = env_channel(&args.env, dialer)?;
    let mut removed = handle.removed();
    loop {
        // The secret is in place before Join is sent: the environment may call Decide as soon as
        // it has admitted the object, before its answer reaches this task.
        let secret = args.object_secret.clone().unwrap_or_else(auth::new_secret);
        secret_slot.set(Some(secret.clone()));
        let joined = join_with_backoff(args, &mut env, dialer, advertise, &secret, token).await?;
        let id = joined.object_id;
        handle.lock().set_object_id(id);
        if let Some(r) = registry {
            r.object_id.store(id, std::sync::atomic::Ordering::Relaxed);
        }
        tracing::info!(object_id = id, class = %args.class, method = args.method.as_str(), env = %args.env, %advertise, lease_ms = joined.lease_ms, "joined");
        // Three heartbeats per lease: one lost or late beat never lapses it.
        let beats = joined.lease_ms > 0;
        let mut beat = tokio::time::interval(Duration::from_millis((u64::from(joined.lease_ms) / 3).max(20)));
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut unreachable_since: Option<std::time::Instant> = None;
        let gone = loop {
            tokio::select! {
                _ = token.cancelled() => {
                    leave(args, &env, id, &secret).await;
                    return Ok(());
                }
                changed = removed.changed() => {
                    if changed.is_err() {
                        return Ok(());
                    }
                    let notice = removed.borrow_and_update().clone();
                    if let Some(n) = notice
                        && n.object_id == id
                    {
                        break if n.environment_stopping { Gone::Restarted(n.reason) } else { Gone::Removed(n.reason) };
                    }
                }
                _ = beat.tick(), if beats => match heartbeat(&env, &joined, &secret).await {
                    Ok(None) => {
                        if let Some(t) = unreachable_since.take() {
                            tracing::info!(object_id = id, after = ?t.elapsed(), "the environment answers heartbeats again");
                        }
                    }
                    Ok(Some(g)) => break g,
                    Err(s) => {
                        if unreachable_since.is_none() {
                            tracing::warn!(object_id = id, error = %format!("{}: {}", s.code(), s.message()), "heartbeat not answered; retrying (the object rejoins if the environment restarted)");
                            unreachable_since = Some(std::time::Instant::now());
                        }
                        // The next beat goes out on a fresh connection, not one that may have died.
                        env = env_channel(&args.env, dialer)?;
                    }
                },
            }
        };
        // Nothing the old membership's environment sends is this object's any more.
        secret_slot.set(None);
        // Nor is its connection: one that broke while the environment stopped can leave a call
        // queued on it forever (tonic's channel does not always notice; hyperium/tonic#1254).
        env = env_channel(&args.env, dialer)?;
        match gone {
            Gone::Removed(reason) => {
                tracing::info!(object_id = id, %reason, "the environment removed this object");
                if !args.rejoin {
                    return Ok(());
                }
                tracing::info!("rejoining (--rejoin)");
            }
            Gone::Restarted(reason) => {
                tracing::info!(object_id = id, %reason, "the environment no longer knows this object; joining again");
            }
        }
    }
}
