//! HTTPS and WSS with rustls (no OpenSSL): a certificate and key from PEM files, or a
//! self-signed one generated for a lab (rcgen), with its SHA-256 fingerprint to check.

use std::path::Path;
use std::sync::Arc;

use sha2::{Digest, Sha256};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::{self, ServerConfig};

/// Why TLS could not be set up (each names the file at fault).
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A file could not be read or holds no PEM of the kind expected.
    #[error("{what} {path}: {reason}")]
    Unreadable {
        /// `certificate` or `key`.
        what: &'static str,
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// The key does not belong to the certificate, or rustls refused the pair.
    #[error("certificate {cert} and key {key} do not go together: {reason}")]
    Mismatched {
        /// The certificate file.
        cert: String,
        /// The key file.
        key: String,
        /// rustls' reason.
        reason: String,
    },
    /// rcgen could not make a certificate.
    #[error("cannot generate a self-signed certificate: {0}")]
    Generate(String),
}

/// A TLS set-up ready to accept connections.
#[derive(Clone)]
pub struct Tls {
    /// The acceptor.
    pub acceptor: TlsAcceptor,
    /// SHA-256 of the leaf certificate (DER), as colon-separated hex.
    pub fingerprint: String,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls")
            .field("fingerprint", &self.fingerprint)
            .finish()
    }
}

/// The SHA-256 fingerprint of a DER certificate, `AB:CD:…`.
pub fn fingerprint(der: &[u8]) -> String {
    Sha256::digest(der)
        .iter()
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(":")
}

fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::aws_lc_rs::default_provider())
}

fn build(
    certs: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
) -> Result<Tls, rustls::Error> {
    let fingerprint = fingerprint(certs[0].as_ref());
    let mut config = ServerConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)?;
    // HTTP/1.1 only: the server's timeouts and caps are per HTTP/1 connection, and the
    // stream's WebSocket upgrade is HTTP/1.1's.
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Tls {
        acceptor: TlsAcceptor::from(Arc::new(config)),
        fingerprint,
    })
}

/// Load a PEM certificate chain and its PEM private key.
pub fn load(cert: &Path, key: &Path) -> Result<Tls, TlsError> {
    let show = |p: &Path| p.display().to_string();
    let unreadable = |what, path: &Path, reason: String| TlsError::Unreadable {
        what,
        path: show(path),
        reason,
    };
    let pem = std::fs::read(cert).map_err(|e| unreadable("certificate", cert, e.to_string()))?;
    let certs = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| unreadable("certificate", cert, e.to_string()))?;
    if certs.is_empty() {
        return Err(unreadable(
            "certificate",
            cert,
            "no PEM CERTIFICATE block".into(),
        ));
    }
    let pem = std::fs::read(key).map_err(|e| unreadable("key", key, e.to_string()))?;
    let private = PrivateKeyDer::from_pem_slice(&pem)
        .map_err(|e| unreadable("key", key, format!("no PEM private key ({e})")))?;
    build(certs, private).map_err(|e| TlsError::Mismatched {
        cert: show(cert),
        key: show(key),
        reason: e.to_string(),
    })
}

/// A self-signed certificate for `names` (host names and IP addresses), and its PEM text
/// (to give clients to trust; the key never leaves memory).
pub fn self_signed(names: &[String]) -> Result<(Tls, String), TlsError> {
    let generated = rcgen::generate_simple_self_signed(names.to_vec())
        .map_err(|e| TlsError::Generate(e.to_string()))?;
    let pem = generated.cert.pem();
    let cert = generated.cert.der().clone();
    let key = PrivateKeyDer::try_from(generated.signing_key.serialize_der())
        .map_err(|e| TlsError::Generate(e.to_string()))?;
    let tls = build(vec![cert], key).map_err(|e| TlsError::Generate(e.to_string()))?;
    Ok((tls, pem))
}

/// The first byte of every TLS connection (a handshake record).
pub const HANDSHAKE_RECORD: u8 = 0x16;

/// What a plain-HTTP request to the TLS port gets before the connection closes.
pub fn plain_http_refusal() -> &'static [u8] {
    concat!(
        "HTTP/1.1 400 Bad Request\r\n",
        "Content-Type: application/json\r\n",
        "Connection: close\r\n",
        "Content-Length: 105\r\n",
        "\r\n",
        r#"{"error":{"code":"https_required","message":"this port speaks HTTPS only: use https:// and wss:// URLs"}}"#,
    )
    .as_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plain_http_refusal_is_a_whole_response_in_the_error_shape() {
        let text = std::str::from_utf8(plain_http_refusal()).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        let length: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("Content-Length: "))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(length, body.len());
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["error"]["code"], "https_required");
    }

    #[test]
    fn a_self_signed_certificate_loads_back_from_its_files_and_a_foreign_key_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let names = vec!["localhost".to_string()];
        let generated = rcgen::generate_simple_self_signed(names.clone()).unwrap();
        let cert = dir.path().join("cert.pem");
        let key = dir.path().join("key.pem");
        std::fs::write(&cert, generated.cert.pem()).unwrap();
        std::fs::write(&key, generated.signing_key.serialize_pem()).unwrap();
        let tls = load(&cert, &key).unwrap();
        assert_eq!(tls.fingerprint, fingerprint(generated.cert.der()));
        assert_eq!(tls.fingerprint.len(), 32 * 3 - 1);

        let other = rcgen::generate_simple_self_signed(names).unwrap();
        std::fs::write(&key, other.signing_key.serialize_pem()).unwrap();
        let e = load(&cert, &key).unwrap_err();
        assert!(
            matches!(e, TlsError::Mismatched { .. }),
            "a key of another certificate: {e}"
        );
        std::fs::write(&key, "not a key").unwrap();
        let e = load(&cert, &key).unwrap_err().to_string();
        assert!(e.contains("key") && e.contains("key.pem"), "{e}");
        let e = load(&dir.path().join("missing.pem"), &key)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("certificate") && e.contains("missing.pem"),
            "{e}"
        );
    }
}
