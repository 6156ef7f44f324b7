//! How values show in error messages: a bad string echoed at most so long, a number in full
//! unless huge or tiny. Every crate's messages use these; this file imports nothing of ours.

/// At most this many characters of a bad value are echoed back in an error message.
pub const ECHO_MAX: usize = 64;

/// `s` for an error message: quoted, and cut to [`ECHO_MAX`] characters when longer (a
/// megabyte-long field must not come back as a megabyte-long message).
pub fn echo(s: &str) -> String {
    if s.chars().count() <= ECHO_MAX {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(ECHO_MAX).collect();
        format!("{head:?}… ({} bytes)", s.len())
    }
}

/// A number as a message shows it: in full unless huge or tiny (1e308 is not 309 digits).
pub fn compact(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e6).contains(&v.abs()) { format!("{v:e}") } else { format!("{v}") }
}
