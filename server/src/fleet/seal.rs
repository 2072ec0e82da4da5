//! The fleet key: what makes the bus trustworthy without sending a reusable secret.
//!
//! One secret per fleet (a file, `fleet.key_file` on each robot, `trident fleet --key-file` on
//! the page) gives two keys, each HMAC-SHA256(secret, label):
//! - the **MAC key** signs every request (commands, `info`, `runs`) over its robot, command,
//!   time and a fresh nonce, and every reply over the request's nonce and what it says
//!   ([`FleetKey::sign`]). A captured request is refused when replayed (the robot remembers
//!   each nonce over the replay window, [`ReplayGuard`]), and a reply that is not signed, or
//!   answers another request, is not believed.
//! - the **seal key** encrypts and authenticates everything published (status, events, cycles)
//!   and the `info`/`runs` replies ([`Sealer`], [`open`]): ChaCha20-Poly1305 under a key per
//!   sender session, HMAC-SHA256(seal key, salt), the message's key expression as associated
//!   data (so a sealed status cannot be replayed as another robot's, or as an event). A peer
//!   without the secret reads none of it and cannot forge any of it.
//!
//! A sealed message: `TSL1`, the session's 16-byte salt, the 8-byte message counter
//! (little-endian; the nonce is 4 zero bytes then the counter), the ciphertext and its tag.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use ring::aead::{Aad, CHACHA20_POLY1305, LessSafeKey, Nonce, UnboundKey};
use ring::hmac;

/// The fewest bytes a fleet secret may have (after trimming white space).
pub const MIN_SECRET_BYTES: usize = 32;

/// How far a request's time may be from the robot's clock, and how long its nonce is
/// remembered [ms].
pub const REPLAY_WINDOW_MS: u64 = 10_000;

/// Nonces remembered at most (only requests signed with the key are remembered, so only a
/// key holder can fill it; beyond it a request is refused `busy`).
const MAX_NONCES: usize = 65_536;

const MAGIC: &[u8; 4] = b"TSL1";
const SALT_BYTES: usize = 16;
const HEADER_BYTES: usize = 4 + SALT_BYTES + 8;

/// A fleet's key (see the module docs).
pub struct FleetKey {
    mac: hmac::Key,
    seal: hmac::Key,
}

impl std::fmt::Debug for FleetKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FleetKey(…)")
    }
}

impl FleetKey {
    /// The key of `secret` (at least [`MIN_SECRET_BYTES`] bytes once trimmed).
    pub fn from_secret(secret: &[u8]) -> Result<Self, String> {
        let secret = secret.trim_ascii();
        if secret.len() < MIN_SECRET_BYTES {
            return Err(format!(
                "a fleet key needs at least {MIN_SECRET_BYTES} bytes ({} given); `trident fleet --key-file FILE` writes a new one",
                secret.len()
            ));
        }
        let root = hmac::Key::new(hmac::HMAC_SHA256, secret);
        let derive =
            |label: &[u8]| hmac::Key::new(hmac::HMAC_SHA256, hmac::sign(&root, label).as_ref());
        Ok(Self {
            mac: derive(b"trident fleet mac v1"),
            seal: derive(b"trident fleet seal v1"),
        })
    }

    /// The key in file `path`.
    pub fn load(path: &Path) -> Result<Self, String> {
        let bytes =
            std::fs::read(path).map_err(|e| format!("fleet key {}: {e}", path.display()))?;
        Self::from_secret(&bytes).map_err(|e| format!("fleet key {}: {e}", path.display()))
    }

    /// The key in `path`, written first (32 random bytes, hex, readable by its owner only)
    /// when there is no such file; whether it was written.
    pub fn load_or_create(path: &Path) -> Result<(Self, bool), String> {
        if path.exists() {
            return Self::load(path).map(|k| (k, false));
        }
        let mut raw = [0u8; 32];
        getrandom::fill(&mut raw).map_err(|e| format!("no random fleet key: {e}"))?;
        let text: String = raw.iter().map(|b| format!("{b:02x}")).collect();
        write_private(path, format!("{text}\n").as_bytes())
            .map_err(|e| format!("fleet key {}: {e}", path.display()))?;
        Self::from_secret(text.as_bytes()).map(|k| (k, true))
    }

    fn message(parts: &[&str]) -> Vec<u8> {
        parts.join("\n").into_bytes()
    }

    /// The MAC of `parts` (joined with newlines), hex.
    pub fn sign(&self, parts: &[&str]) -> String {
        hex(hmac::sign(&self.mac, &Self::message(parts)).as_ref())
    }

    /// Whether `mac_hex` is the MAC of `parts` (compared in constant time).
    pub fn verify(&self, parts: &[&str], mac_hex: &str) -> bool {
        unhex(mac_hex)
            .is_some_and(|mac| hmac::verify(&self.mac, &Self::message(parts), &mac).is_ok())
    }

    fn session_key(&self, salt: &[u8]) -> LessSafeKey {
        let tag = hmac::sign(&self.seal, salt);
        // 32 bytes, CHACHA20_POLY1305's key length: cannot fail.
        let unbound = UnboundKey::new(&CHACHA20_POLY1305, &tag.as_ref()[..32])
            .unwrap_or_else(|_| unreachable!("a 32-byte key"));
        LessSafeKey::new(unbound)
    }
}

/// Write `bytes` to a new file at `path` that only its owner may read (mode 0600); an existing
/// file is an error (never overwritten).
pub fn write_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// Bytes as lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

/// A fresh request nonce: 16 random bytes, hex.
pub fn new_nonce() -> Result<String, String> {
    let mut raw = [0u8; 16];
    getrandom::fill(&mut raw).map_err(|e| format!("no random nonce: {e}"))?;
    Ok(hex(&raw))
}

/// Seals what one sender publishes (a session of its own: a random salt, a counter).
pub struct Sealer {
    salt: [u8; SALT_BYTES],
    key: LessSafeKey,
    counter: AtomicU64,
}

impl std::fmt::Debug for Sealer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Sealer(…)")
    }
}

impl Sealer {
    /// A new session under `key`.
    pub fn new(key: &FleetKey) -> Result<Self, String> {
        let mut salt = [0u8; SALT_BYTES];
        getrandom::fill(&mut salt).map_err(|e| format!("no random salt: {e}"))?;
        Ok(Self {
            key: key.session_key(&salt),
            salt,
            counter: AtomicU64::new(0),
        })
    }

    /// `plaintext` sealed for key expression `key_expr`.
    pub fn seal(&self, key_expr: &str, plaintext: &[u8]) -> Vec<u8> {
        let counter = self.counter.fetch_add(1, Ordering::Relaxed) + 1;
        let mut out = Vec::with_capacity(HEADER_BYTES + plaintext.len() + 16);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&self.salt);
        out.extend_from_slice(&counter.to_le_bytes());
        let mut body = plaintext.to_vec();
        // Fails only past ChaCha20's 256 GiB message limit.
        if self
            .key
            .seal_in_place_append_tag(nonce(counter), Aad::from(key_expr.as_bytes()), &mut body)
            .is_err()
        {
            return Vec::new();
        }
        out.extend_from_slice(&body);
        out
    }
}

fn nonce(counter: u64) -> Nonce {
    let mut n = [0u8; 12];
    n[4..].copy_from_slice(&counter.to_le_bytes());
    Nonce::assume_unique_for_key(n)
}

/// A sealed message opened.
#[derive(Debug, Clone, PartialEq)]
pub struct Opened {
    /// The sender session's salt.
    pub salt: [u8; SALT_BYTES],
    /// Its counter (each message's own, increasing).
    pub counter: u64,
    /// What was sealed.
    pub plaintext: Vec<u8>,
}

/// Open `payload`, sealed for `key_expr`; `None` unless it was sealed with this fleet's key
/// for this key expression and is whole.
pub fn open(key: &FleetKey, key_expr: &str, payload: &[u8]) -> Option<Opened> {
    if payload.len() < HEADER_BYTES + 16 || &payload[..4] != MAGIC {
        return None;
    }
    let salt: [u8; SALT_BYTES] = payload[4..4 + SALT_BYTES].try_into().ok()?;
    let counter = u64::from_le_bytes(payload[4 + SALT_BYTES..HEADER_BYTES].try_into().ok()?);
    let mut body = payload[HEADER_BYTES..].to_vec();
    let plain = key
        .session_key(&salt)
        .open_in_place(nonce(counter), Aad::from(key_expr.as_bytes()), &mut body)
        .ok()?;
    let n = plain.len();
    body.truncate(n);
    Some(Opened {
        salt,
        counter,
        plaintext: body,
    })
}

/// The newest counter seen per sender and stream: a sealed message is taken once, in order
/// (a replayed or reordered one is dropped; a new salt is a sender that started again).
#[derive(Debug, Default)]
pub struct Freshness(HashMap<String, ([u8; SALT_BYTES], u64)>);

impl Freshness {
    /// Whether `opened`, from stream `key_expr`, is newer than everything taken from it.
    pub fn take(&mut self, key_expr: &str, opened: &Opened) -> bool {
        match self.0.get_mut(key_expr) {
            Some((salt, last)) if *salt == opened.salt => {
                let newer = opened.counter > *last;
                if newer {
                    *last = opened.counter;
                }
                newer
            }
            _ => {
                self.0
                    .insert(key_expr.to_string(), (opened.salt, opened.counter));
                true
            }
        }
    }
}

/// The robot's memory of request nonces over the replay window.
#[derive(Debug, Default)]
pub struct ReplayGuard(Mutex<HashMap<String, u64>>);

/// Why a signed request is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replay {
    /// Its time is outside the window of the robot's clock.
    Stale,
    /// Its nonce was seen within the window.
    Replayed,
    /// Too many nonces to remember (only key holders get this far).
    Full,
}

impl ReplayGuard {
    /// Take a request of time `unix_ms` with `nonce`, at `now_ms`: once only, within the window.
    pub fn take(&self, nonce: &str, unix_ms: u64, now_ms: u64) -> Result<(), Replay> {
        if unix_ms.abs_diff(now_ms) > REPLAY_WINDOW_MS {
            return Err(Replay::Stale);
        }
        let Ok(mut seen) = self.0.lock() else {
            return Err(Replay::Full);
        };
        if seen.contains_key(nonce) {
            return Err(Replay::Replayed);
        }
        if seen.len() >= MAX_NONCES {
            seen.retain(|_, t| t.abs_diff(now_ms) <= REPLAY_WINDOW_MS);
            if seen.len() >= MAX_NONCES {
                return Err(Replay::Full);
            }
        }
        seen.insert(nonce.to_string(), unix_ms);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(secret: &str) -> FleetKey {
        FleetKey::from_secret(secret.as_bytes()).unwrap()
    }

    const SECRET: &str = "0123456789abcdef0123456789abcdef";

    #[test]
    fn a_short_secret_is_refused() {
        assert!(FleetKey::from_secret(b"  short  ").is_err());
        assert!(FleetKey::from_secret(SECRET.as_bytes()).is_ok());
    }

    #[test]
    fn a_signature_holds_for_its_parts_and_key_only() {
        let k = key(SECRET);
        let mac = k.sign(&["r1", "cmd/estop", "1000", "ab"]);
        assert!(k.verify(&["r1", "cmd/estop", "1000", "ab"], &mac));
        assert!(!k.verify(&["r2", "cmd/estop", "1000", "ab"], &mac));
        assert!(!k.verify(&["r1", "cmd/stop", "1000", "ab"], &mac));
        let other = key("another secret of at least 32 bytes!");
        assert!(!other.verify(&["r1", "cmd/estop", "1000", "ab"], &mac));
        assert!(!k.verify(&["r1", "cmd/estop", "1000", "ab"], "zz"));
    }

    #[test]
    fn sealed_messages_open_for_their_key_expression_and_key_only() {
        let k = key(SECRET);
        let sealer = Sealer::new(&k).unwrap();
        let sealed = sealer.seal("trident/r1/status", b"{\"mode\":\"idle\"}");
        let opened = open(&k, "trident/r1/status", &sealed).unwrap();
        assert_eq!(opened.plaintext, b"{\"mode\":\"idle\"}");
        assert_eq!(opened.counter, 1);
        assert!(
            open(&k, "trident/r2/status", &sealed).is_none(),
            "another robot's"
        );
        assert!(
            open(&k, "trident/r1/events", &sealed).is_none(),
            "another stream"
        );
        assert!(
            open(
                &key("another secret of at least 32 bytes!"),
                "trident/r1/status",
                &sealed
            )
            .is_none()
        );
        let mut tampered = sealed.clone();
        *tampered.last_mut().unwrap() ^= 1;
        assert!(open(&k, "trident/r1/status", &tampered).is_none());
        assert!(open(&k, "trident/r1/status", b"{\"mode\":\"idle\"}").is_none());
    }

    #[test]
    fn freshness_takes_each_message_once_and_a_new_session() {
        let k = key(SECRET);
        let (a, b) = (Sealer::new(&k).unwrap(), Sealer::new(&k).unwrap());
        let mut fresh = Freshness::default();
        let m1 = open(&k, "s", &a.seal("s", b"1")).unwrap();
        let m2 = open(&k, "s", &a.seal("s", b"2")).unwrap();
        assert!(fresh.take("s", &m1));
        assert!(fresh.take("s", &m2));
        assert!(!fresh.take("s", &m1), "replayed");
        assert!(!fresh.take("s", &m2), "again");
        let n1 = open(&k, "s", &b.seal("s", b"1")).unwrap();
        assert!(fresh.take("s", &n1), "a sender that started again");
    }

    #[test]
    fn the_replay_guard_takes_a_nonce_once_within_the_window() {
        let guard = ReplayGuard::default();
        let now = 1_000_000;
        assert_eq!(guard.take("n1", now - 500, now), Ok(()));
        assert_eq!(guard.take("n1", now - 500, now + 10), Err(Replay::Replayed));
        assert_eq!(
            guard.take("n2", now - REPLAY_WINDOW_MS - 1, now),
            Err(Replay::Stale)
        );
        assert_eq!(
            guard.take("n3", now + REPLAY_WINDOW_MS + 1, now),
            Err(Replay::Stale)
        );
        assert_eq!(guard.take("n4", now, now), Ok(()));
    }

    #[test]
    fn a_new_key_file_is_written_once_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fleet.key");
        let (k1, created) = FleetKey::load_or_create(&path).unwrap();
        assert!(created);
        let (k2, created) = FleetKey::load_or_create(&path).unwrap();
        assert!(!created);
        let mac = k1.sign(&["x"]);
        assert!(k2.verify(&["x"], &mac));
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
    }
}
