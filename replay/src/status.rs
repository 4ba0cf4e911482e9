//! How the client reads a shard's answer (a `tonic::Status`): whether the shard was unreachable or the
//! call never left, what a refusal says it stored ([`ACCEPTED_BATCHES`], [`PARTIAL_ROWS`]), whether the
//! rest may be sent again ([`RETRYABLE`]), and the replay [`Error`] it becomes. The code and the
//! metadata keys decide, never a message's text.

use crate::error::Error;
use crate::service::{ACCEPTED_BATCHES, PARTIAL_ROWS, RETRYABLE};

/// Whether a failure says the shard is unreachable (rather than that the request was bad). Replay's
/// own refusals carry [`ACCEPTED_BATCHES`] metadata and are read by [`accepted`] first.
pub(crate) fn is_transport(s: &tonic::Status) -> bool {
    matches!(
        s.code(),
        tonic::Code::Unavailable
            | tonic::Code::Unknown
            | tonic::Code::Cancelled
            | tonic::Code::Internal
            | tonic::Code::DeadlineExceeded
    )
}

/// What a shard's refusal says it stored: whole batches and rows of the next.
pub(crate) fn accepted(s: &tonic::Status) -> Option<(usize, usize)> {
    let read = |key| s.metadata().get(key)?.to_str().ok()?.parse::<usize>().ok();
    Some((read(ACCEPTED_BATCHES)?, read(PARTIAL_ROWS).unwrap_or(0)))
}

/// Whether the rest of a call that a shard answered with `s` (what it stored being in [`accepted`]) may
/// be sent again: the shard's rate limiter held it past the insert timeout (DEADLINE_EXCEEDED), the
/// shard is closing (UNAVAILABLE), or it was busy (RESOURCE_EXHAUSTED with [`RETRYABLE`]). Any other
/// refusal is of the batch itself (bad input, an oversized message: RESOURCE_EXHAUSTED without the key)
/// and would be refused again. The code and the key decide, never the message's text.
pub(crate) fn may_resend(s: &tonic::Status) -> bool {
    match s.code() {
        tonic::Code::DeadlineExceeded | tonic::Code::Unavailable => true,
        tonic::Code::ResourceExhausted => s.metadata().get(RETRYABLE).is_some(),
        _ => false,
    }
}

/// Whether the call failed before it could reach the server: tonic marks every failure of making the
/// connection (refused, the name not resolving, the connect timeout, the TLS handshake) with
/// [`tonic::ConnectError`], so nothing was sent. A connection that broke once established may have
/// delivered the call, so it does not count.
pub(crate) fn never_sent(s: &tonic::Status) -> bool {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = std::error::Error::source(s);
    while let Some(e) = cur {
        if e.is::<tonic::ConnectError>()
            || e.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::ConnectionRefused)
        {
            return true;
        }
        cur = e.source();
    }
    false
}

/// The replay error a shard's refusal `s` stands for.
pub(crate) fn status_to_error(s: tonic::Status) -> Error {
    match s.code() {
        tonic::Code::NotFound => Error::UnknownTable(s.message().into()),
        tonic::Code::DeadlineExceeded => Error::Unavailable(s.message().into()),
        tonic::Code::Unauthenticated | tonic::Code::PermissionDenied => Error::Refused(s.message().into()),
        code => Error::Rejected { code, message: s.message().into() },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::{Code, Status};

    fn status(code: Code, text: &str, retryable: bool) -> Status {
        let mut s = Status::new(code, text);
        if retryable {
            s.metadata_mut().insert(RETRYABLE, "1".parse().unwrap());
        }
        s
    }

    #[test]
    fn a_refusal_is_read_by_its_code_and_key_not_its_text() {
        // Rate-limited and closing shards: resend, whatever the message says.
        for text in ["insert waited 10s on the rate limiter of table \"shared\"", "", "too large"] {
            assert!(may_resend(&status(Code::DeadlineExceeded, text, false)), "{text:?}");
            assert!(may_resend(&status(Code::Unavailable, text, false)), "{text:?}");
        }
        // Busy (the key) against oversized (no key): the text does not matter either way.
        assert!(may_resend(&status(Code::ResourceExhausted, "message length too large", true)));
        assert!(!may_resend(&status(Code::ResourceExhausted, "busy: rate limiter", false)));
        assert!(!may_resend(&status(Code::ResourceExhausted, "", false)));
        assert!(!may_resend(&status(Code::InvalidArgument, "rate limiter", true)));
    }
}
