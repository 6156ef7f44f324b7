//! Credentials on gRPC calls: bearer tokens (`authorization: Bearer …`) for a service's
//! protected RPCs, per-object secrets (`x-paprl-object-secret`) between the environment and an
//! object's agent, both compared in constant time, and the drawing of new secrets. What each
//! service protects is in docs/operations.md.

use rand::RngCore;
use subtle::ConstantTimeEq;
use tonic::Status;
use tonic::metadata::{AsciiMetadataValue, MetadataMap};

use crate::server::Secret;

/// The metadata key that carries an object's secret.
pub const OBJECT_SECRET_HEADER: &str = "x-paprl-object-secret";
/// Bounds of an object secret chosen by an agent, in bytes.
pub const MIN_SECRET_LEN: usize = 16;
pub const MAX_SECRET_LEN: usize = 128;

/// Equal in time that depends only on the lengths, never on where the strings differ.
pub fn constant_time_eq(a: &str, b: &str) -> bool {
    a.len() == b.len() && bool::from(a.as_bytes().ct_eq(b.as_bytes()))
}

/// A new random secret: 32 bytes from the thread's CSPRNG (seeded by the OS), hex.
pub fn new_secret() -> Secret {
    let mut b = [0u8; 32];
    rand::rng().fill_bytes(&mut b);
    b.iter().map(|x| format!("{x:02x}")).collect::<String>().parse().unwrap_or_else(|e| match e {})
}

/// Checks a secret an agent proposes: length and characters (it travels as metadata).
pub fn validate_secret(field: &str, s: &str) -> Result<(), Status> {
    if !(MIN_SECRET_LEN..=MAX_SECRET_LEN).contains(&s.len()) {
        return Err(Status::invalid_argument(format!(
            "{field} is {} bytes; allowed {MIN_SECRET_LEN}..={MAX_SECRET_LEN} (or empty: the environment draws one)",
            s.len()
        )));
    }
    if !s.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(Status::invalid_argument(format!(
            "{field} must be printable ASCII without spaces (it is sent as gRPC metadata)"
        )));
    }
    Ok(())
}

fn header(value: &str, what: &str) -> Result<AsciiMetadataValue, Status> {
    value.parse().map_err(|_| Status::invalid_argument(format!("{what} holds characters not allowed in gRPC metadata")))
}

/// Adds `authorization: Bearer <token>` to a request's metadata.
pub fn set_bearer(md: &mut MetadataMap, token: &Secret) -> Result<(), Status> {
    md.insert("authorization", header(&format!("Bearer {}", token.expose()), "the token")?);
    Ok(())
}

/// Adds the object secret to a request's metadata.
pub fn set_object_secret(md: &mut MetadataMap, secret: &Secret) -> Result<(), Status> {
    md.insert(OBJECT_SECRET_HEADER, header(secret.expose(), "the object secret")?);
    Ok(())
}

/// The bearer token a request carries, if any.
pub fn bearer(md: &MetadataMap) -> Option<&str> {
    md.get("authorization")?.to_str().ok()?.strip_prefix("Bearer ")
}

/// The object secret a request carries, if any.
pub fn object_secret(md: &MetadataMap) -> Option<&str> {
    md.get(OBJECT_SECRET_HEADER)?.to_str().ok()
}

/// `Ok` when `expected` is `None` (the service runs without a token) or the request carries it.
/// `rpc` names the call in the refusal.
pub fn require_bearer(md: &MetadataMap, expected: Option<&Secret>, rpc: &str) -> Result<(), Status> {
    let Some(expected) = expected else { return Ok(()) };
    match bearer(md) {
        Some(got) if constant_time_eq(got, expected.expose()) => Ok(()),
        Some(_) => Err(Status::unauthenticated(format!("{rpc}: the bearer token is not this server's"))),
        None => Err(Status::unauthenticated(format!(
            "{rpc} needs `authorization: Bearer <token>` (this server runs with --token)"
        ))),
    }
}

/// Whether a request carries exactly this object secret.
pub fn has_object_secret(md: &MetadataMap, expected: &Secret) -> bool {
    object_secret(md).is_some_and(|got| constant_time_eq(got, expected.expose()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn secrets_are_fresh_and_compare_only_when_equal() {
        let a = new_secret();
        let b = new_secret();
        assert_eq!(a.expose().len(), 64);
        assert_ne!(a, b);
        assert!(constant_time_eq(a.expose(), a.expose()));
        assert!(!constant_time_eq(a.expose(), b.expose()));
        assert!(!constant_time_eq("abc", "abcd"));
        validate_secret("object_secret", a.expose()).unwrap();
        assert!(validate_secret("object_secret", "short").unwrap_err().message().contains("allowed 16..=128"));
        assert!(validate_secret("object_secret", "has a space in it ok").is_err());
    }

    #[test]
    fn bearer_checks_name_the_rpc_and_accept_only_the_token() {
        let token: Secret = "t0ken-of-the-server".parse().unwrap();
        let mut md = MetadataMap::new();
        assert!(require_bearer(&md, None, "Join").is_ok());
        let e = require_bearer(&md, Some(&token), "Join").unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        assert!(e.message().starts_with("Join needs"), "{}", e.message());
        set_bearer(&mut md, &"other".parse().unwrap()).unwrap();
        assert_eq!(require_bearer(&md, Some(&token), "Join").unwrap_err().code(), tonic::Code::Unauthenticated);
        set_bearer(&mut md, &token).unwrap();
        assert!(require_bearer(&md, Some(&token), "Join").is_ok());
        assert!(!e.message().contains(token.expose()));
    }
}
