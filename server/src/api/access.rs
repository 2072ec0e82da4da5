//! Who may do what: bearer tokens for two roles, the operator's control lease, and a per-client
//! rate limit on mutating requests. Pure logic over explicit time, so it is tested without a
//! clock.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use axum::http::{HeaderMap, StatusCode, header};
use serde::Serialize;

use super::error::ApiError;

/// A caller's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Watches everything, commands nothing (but stop and e-stop).
    Viewer,
    /// May take the lease and command motion.
    Operator,
}

impl Role {
    /// `viewer` or `operator`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
        }
    }
}

/// The configured tokens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tokens {
    /// Operator token.
    pub operator: String,
    /// Viewer token.
    pub viewer: String,
}

/// A random token: 128 bits from the OS's generator (getrandom), as hex. Start-up fails rather
/// than falling back to anything weaker.
pub fn generate_token() -> Result<String, getrandom::Error> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compare in constant time, length included: both sides are hashed to 32 bytes (SHA-256)
/// and the digests compared with `subtle`, so the time taken says nothing about the token, a
/// prefix of it, or its length.
pub fn same(a: &str, b: &str) -> bool {
    use sha2::{Digest, Sha256};
    use subtle::ConstantTimeEq;
    let (da, db) = (Sha256::digest(a.as_bytes()), Sha256::digest(b.as_bytes()));
    da.as_slice().ct_eq(db.as_slice()).into()
}

impl Tokens {
    /// The role of `token`, if it is one of ours.
    pub fn role_of(&self, token: &str) -> Option<Role> {
        if same(token, &self.operator) {
            Some(Role::Operator)
        } else if same(token, &self.viewer) {
            Some(Role::Viewer)
        } else {
            None
        }
    }

    /// The caller's role from `Authorization: Bearer T` (or `query_token` where the route allows
    /// it); 401 without a valid token.
    pub fn authenticate(
        &self,
        headers: &HeaderMap,
        query_token: Option<&str>,
    ) -> Result<(Role, String), ApiError> {
        let header_token = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(bearer_token)
            .map(str::trim);
        let Some(token) = header_token.or(query_token) else {
            return Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "send `Authorization: Bearer TOKEN` (the tokens are printed when the server starts)",
            ));
        };
        match self.role_of(token) {
            Some(role) => Ok((role, token.to_string())),
            None => Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "unknown token",
            )),
        }
    }
}

/// The token of an `Authorization` value whose scheme is `Bearer` in any case (RFC 7235: auth
/// schemes are case-insensitive). Also the fleet page's.
pub fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim_start().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then_some(token)
}

/// Whether `sent` is the live lease's id (compared in constant time, like the tokens).
fn is_lease(lease: &Lease, sent: Option<&str>) -> bool {
    sent.is_some_and(|id| same(id, &lease.id))
}

/// 403 unless `role` is at least `needed`.
pub fn require(role: Role, needed: Role) -> Result<(), ApiError> {
    if role >= needed {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            "this needs the operator token; viewers may watch, stop and e-stop",
        ))
    }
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
}

/// The header that carries the lease id.
pub const LEASE_HEADER: &str = "x-lease-id";

impl LeaseBook {
    fn live(&mut self, now: Instant) -> Option<&Lease> {
        if self.current.as_ref().is_some_and(|l| l.expires <= now) {
            self.current = None;
        }
        self.current.as_ref()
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

    fn tokens() -> Tokens {
        Tokens {
            operator: "operator-token".into(),
            viewer: "viewer-token".into(),
        }
    }

    #[test]
    fn tokens_map_to_roles() {
        let t = tokens();
        let mut h = HeaderMap::new();
        assert_eq!(t.authenticate(&h, None).unwrap_err().status, 401);
        h.insert(
            header::AUTHORIZATION,
            "Bearer viewer-token".parse().unwrap(),
        );
        assert_eq!(t.authenticate(&h, None).unwrap().0, Role::Viewer);
        h.insert(header::AUTHORIZATION, "Bearer nope".parse().unwrap());
        assert_eq!(t.authenticate(&h, None).unwrap_err().status, 401);
        assert_eq!(
            t.authenticate(&HeaderMap::new(), Some("operator-token"))
                .unwrap()
                .0,
            Role::Operator
        );
        assert_eq!(
            require(Role::Viewer, Role::Operator).unwrap_err().status,
            403
        );
        assert!(require(Role::Operator, Role::Viewer).is_ok());
        assert_ne!(generate_token().unwrap(), generate_token().unwrap());
        assert_eq!(generate_token().unwrap().len(), 32);
        assert!(same("abc", "abc"));
        assert!(!same("abc", "abd"));
        assert!(!same("abc", "abcd"));
        assert!(!same("", "a"));
    }

    /// RFC 7235: the scheme is case-insensitive; the token is not.
    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        let t = tokens();
        for value in [
            "bearer viewer-token",
            "BEARER viewer-token",
            "BeArEr viewer-token",
        ] {
            let mut h = HeaderMap::new();
            h.insert(header::AUTHORIZATION, value.parse().unwrap());
            assert_eq!(t.authenticate(&h, None).unwrap().0, Role::Viewer, "{value}");
        }
        let mut h = HeaderMap::new();
        h.insert(
            header::AUTHORIZATION,
            "Bearer VIEWER-TOKEN".parse().unwrap(),
        );
        assert!(t.authenticate(&h, None).is_err());
        h.insert(header::AUTHORIZATION, "Basic viewer-token".parse().unwrap());
        assert!(t.authenticate(&h, None).is_err());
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
