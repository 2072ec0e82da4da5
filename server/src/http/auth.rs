//! Who may do what: bearer tokens for two roles, compared in constant time. Shared by the
//! robot's API and the fleet page.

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
}
