//! The operator's control lease and a per-client rate limit on mutating requests. Pure logic
//! over explicit time, so it is tested without a clock. The tokens and roles are
//! [`crate::http::auth`]'s (the fleet page checks them too).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use axum::http::StatusCode;
use serde::Serialize;

pub use crate::http::auth::{Role, Tokens, bearer_token, generate_token, require, same};
use crate::http::error::ApiError;

/// Whether `sent` is the live lease's id (compared in constant time, like the tokens).
fn is_lease(lease: &Lease, sent: Option<&str>) -> bool {
    sent.is_some_and(|id| same(id, &lease.id))
}

/// The control lease: one operator client at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct Lease {
    /// Its id, sent back by the holder in `X-Lease-Id`.
    pub id: String,
    /// Who holds it (a name the client gave).
    pub holder: String,
    /// When it ends unless renewed.
    pub expires: Instant,
}

/// What the API says about the lease.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct LeaseView {
    /// The holder's name.
    pub holder: String,
    /// Seconds until it expires.
    pub expires_in_s: f64,
}

/// The lease slot.
#[derive(Debug, Default)]
pub struct LeaseBook {
    current: Option<Lease>,
    /// The last lease that ran out without being renewed or given back, until it is told.
    lapsed: Option<Lease>,
}

/// The header that carries the lease id.
pub const LEASE_HEADER: &str = "x-lease-id";

impl LeaseBook {
    fn live(&mut self, now: Instant) -> Option<&Lease> {
        if self.current.as_ref().is_some_and(|l| l.expires <= now) {
            self.lapsed = self.current.take();
        }
        self.current.as_ref()
    }

    /// The lease that ran out (nobody renewed it: a tab closed without giving it back, a
    /// client gone) since the last call, once.
    pub fn take_lapsed(&mut self, now: Instant) -> Option<Lease> {
        self.live(now);
        self.lapsed.take()
    }

    /// The holder's name when `id` is the live lease (`None` otherwise).
    pub fn holder_of(&mut self, id: Option<&str>, now: Instant) -> Option<String> {
        self.live(now)
            .filter(|l| is_lease(l, id))
            .map(|l| l.holder.clone())
    }

    /// Who holds it now.
    pub fn view(&mut self, now: Instant) -> Option<LeaseView> {
        self.live(now).map(|l| LeaseView {
            holder: l.holder.clone(),
            expires_in_s: l.expires.saturating_duration_since(now).as_secs_f64(),
        })
    }

    /// Take it (or renew it, when `id` is the current one); 409 when someone else holds it.
    /// With `take_over`, a holder of the same name takes it from its other session (a second
    /// tab, or one that closed without giving it back): the old lease id stops working.
    pub fn acquire(
        &mut self,
        id: Option<&str>,
        holder: &str,
        take_over: bool,
        ttl: Duration,
        now: Instant,
    ) -> Result<Lease, ApiError> {
        match self.live(now) {
            Some(l) if !(is_lease(l, id) || take_over && l.holder == holder) => {
                let left_s = l.expires.saturating_duration_since(now).as_secs_f64();
                let mut message = format!(
                    "the control lease is held by {:?} for another {left_s:.1} s",
                    l.holder
                );
                if take_over {
                    message += &format!("; only {:?} may take it over", l.holder);
                }
                Err(ApiError::conflict("lease_held", message))
            }
            _ => {
                let lease = Lease {
                    id: match (id, &self.current) {
                        (Some(id), Some(l)) if same(id, &l.id) => id.to_string(),
                        _ => generate_token().map_err(ApiError::internal)?,
                    },
                    holder: holder.to_string(),
                    expires: now + ttl,
                };
                self.current = Some(lease.clone());
                Ok(lease)
            }
        }
    }

    /// Give it back; 409 if `id` is not the holder's.
    pub fn release(&mut self, id: Option<&str>, now: Instant) -> Result<(), ApiError> {
        match self.live(now) {
            None => Ok(()),
            Some(l) if is_lease(l, id) => {
                self.current = None;
                Ok(())
            }
            Some(_) => Err(ApiError::conflict(
                "lease_held",
                "the lease is held by another client",
            )),
        }
    }

    /// 409 unless `id` is the live lease.
    pub fn check(&mut self, id: Option<&str>, now: Instant) -> Result<(), ApiError> {
        match self.live(now) {
            Some(l) if is_lease(l, id) => Ok(()),
            Some(l) => Err(ApiError::conflict(
                "lease_held",
                format!(
                    "the control lease is held by {:?}; motion needs it (header X-Lease-Id)",
                    l.holder
                ),
            )),
            None => Err(ApiError::conflict(
                "no_lease",
                "motion needs the control lease: POST /api/lease, then send its id in X-Lease-Id",
            )),
        }
    }
}

/// Token buckets per client.
#[derive(Debug)]
pub struct RateLimiter {
    per_s: f64,
    burst: f64,
    buckets: HashMap<String, (f64, Instant)>,
}

impl RateLimiter {
    /// `per_s` sustained, `burst` at once.
    pub fn new(per_s: f64, burst: f64) -> Self {
        Self {
            per_s,
            burst,
            buckets: HashMap::new(),
        }
    }

    /// Take one request for `client`; 429 with Retry-After when its bucket is empty.
    pub fn take(&mut self, client: &str, now: Instant) -> Result<(), ApiError> {
        if self.buckets.len() > 10_000 {
            // Forget idle clients rather than grow without bound.
            let burst = self.burst;
            let per_s = self.per_s;
            self.buckets.retain(|_, (tokens, at)| {
                *tokens + now.saturating_duration_since(*at).as_secs_f64() * per_s < burst
            });
        }
        let (tokens, at) = self
            .buckets
            .entry(client.to_string())
            .or_insert((self.burst, now));
        *tokens = (*tokens + now.saturating_duration_since(*at).as_secs_f64() * self.per_s)
            .min(self.burst);
        *at = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            Ok(())
        } else {
            let wait = ((1.0 - *tokens) / self.per_s).ceil().max(1.0) as u64;
            let mut e = ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "rate_limited",
                format!(
                    "more than {} requests/s (burst {}); retry in {wait} s",
                    self.per_s, self.burst
                ),
            );
            e.retry_after_s = Some(wait);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lease_that_ran_out_is_told_once_and_one_given_back_never() {
        let mut book = LeaseBook::default();
        let t0 = Instant::now();
        let ttl = Duration::from_secs(10);
        book.acquire(None, "ada", false, ttl, t0).unwrap();
        assert_eq!(book.take_lapsed(t0 + Duration::from_secs(9)), None);
        let lapsed = book
            .take_lapsed(t0 + Duration::from_secs(11))
            .expect("it ran out");
        assert_eq!(lapsed.holder, "ada");
        assert_eq!(
            book.take_lapsed(t0 + Duration::from_secs(12)),
            None,
            "told twice"
        );
        let given = book
            .acquire(None, "bob", false, ttl, t0 + Duration::from_secs(12))
            .unwrap();
        book.release(Some(&given.id), t0 + Duration::from_secs(13))
            .unwrap();
        assert_eq!(
            book.take_lapsed(t0 + Duration::from_secs(30)),
            None,
            "a release is no lapse"
        );
    }

    #[test]
    fn the_same_holder_may_take_the_lease_over_and_no_one_else() {
        let mut book = LeaseBook::default();
        let t0 = Instant::now();
        let ttl = Duration::from_secs(10);
        let first = book.acquire(None, "ada", false, ttl, t0).unwrap();
        let refused = book.acquire(None, "bob", true, ttl, t0).unwrap_err();
        assert_eq!(refused.status, 409);
        assert!(
            refused.message.contains("only \"ada\""),
            "{}",
            refused.message
        );
        assert_eq!(
            book.acquire(None, "ada", false, ttl, t0)
                .unwrap_err()
                .status,
            409
        );
        let second = book.acquire(None, "ada", true, ttl, t0).unwrap();
        assert_ne!(second.id, first.id);
        book.check(Some(&second.id), t0).unwrap();
        assert_eq!(book.check(Some(&first.id), t0).unwrap_err().status, 409);
    }

    #[test]
    fn one_lease_holder_at_a_time_with_expiry() {
        let mut book = LeaseBook::default();
        let t0 = Instant::now();
        let ttl = Duration::from_secs(10);
        let a = book.acquire(None, "alice", false, ttl, t0).unwrap();
        assert_eq!(
            book.acquire(None, "bob", false, ttl, t0)
                .unwrap_err()
                .status,
            409
        );
        book.check(Some(&a.id), t0).unwrap();
        assert_eq!(book.check(Some("other"), t0).unwrap_err().status, 409);
        // Renewal keeps the id and moves the expiry.
        let renewed = book
            .acquire(Some(&a.id), "alice", false, ttl, t0 + ttl / 2)
            .unwrap();
        assert_eq!(renewed.id, a.id);
        book.check(Some(&a.id), t0 + ttl).unwrap();
        // After expiry anyone may take it.
        let b = book.acquire(None, "bob", false, ttl, t0 + ttl * 2).unwrap();
        assert_eq!(
            book.check(Some(&a.id), t0 + ttl * 2).unwrap_err().status,
            409
        );
        assert_eq!(
            book.release(Some(&a.id), t0 + ttl * 2).unwrap_err().status,
            409
        );
        book.release(Some(&b.id), t0 + ttl * 2).unwrap();
        assert_eq!(book.view(t0 + ttl * 2), None);
    }

    #[test]
    fn the_rate_limit_allows_a_burst_then_the_sustained_rate() {
        let mut r = RateLimiter::new(10.0, 5.0);
        let t0 = Instant::now();
        for _ in 0..5 {
            r.take("a", t0).unwrap();
        }
        let e = r.take("a", t0).unwrap_err();
        assert_eq!(
            (e.status, e.retry_after_s),
            (StatusCode::TOO_MANY_REQUESTS, Some(1))
        );
        r.take("b", t0).unwrap();
        r.take("a", t0 + Duration::from_millis(100)).unwrap();
    }
}
