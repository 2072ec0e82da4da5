//! Plain HTTP/1.1 over loopback for the servers under test: one request per connection
//! (`Connection: close`), from a chosen loopback source address where a test plays several
//! clients, and the answer split into status and body (chunked bodies decoded).

use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::time::Duration;

/// A port free on loopback now (for a Zenoh endpoint or a viewer, which need one named in
/// advance).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// A TCP connection to `addr` from the loopback address `from`.
pub fn connect_from(from: IpAddr, addr: SocketAddr) -> TcpStream {
    use socket2::{Domain, Socket, Type};
    let socket = Socket::new(Domain::IPV4, Type::STREAM, None).expect("socket");
    socket
        .bind(&SocketAddr::new(from, 0).into())
        .unwrap_or_else(|e| panic!("bind {from}: {e}"));
    socket.connect(&addr.into()).expect("connect");
    socket.into()
}

/// Write one request on `stream` and read the whole answer (`Connection: close`); (status,
/// body bytes).
pub fn exchange(
    mut stream: TcpStream,
    token: &str,
    method: &str,
    path: &str,
    extra_headers: &str,
    body: &str,
) -> (u16, Vec<u8>) {
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {token}\r\n{extra_headers}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).expect("write");
    let mut response = Vec::new();
    stream.read_to_end(&mut response).expect("read");
    parse_response(&response)
}

/// One whole HTTP/1.1 answer as read off the wire: (status, body bytes), the body decoded
/// where it came `Transfer-Encoding: chunked`.
pub fn parse_response(response: &[u8]) -> (u16, Vec<u8>) {
    let head_end = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(response.len(), |i| i + 4);
    let head = String::from_utf8_lossy(&response[..head_end]);
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {head:?}"));
    let chunked = head.lines().skip(1).any(|line| {
        line.split_once(':').is_some_and(|(name, value)| {
            name.trim().eq_ignore_ascii_case("transfer-encoding")
                && value.trim().eq_ignore_ascii_case("chunked")
        })
    });
    let body = &response[head_end..];
    (
        status,
        if chunked {
            dechunk(body)
        } else {
            body.to_vec()
        },
    )
}

/// The data of a chunked body: each chunk's size line (hexadecimal, maybe with extensions
/// after `;`), its bytes and a CRLF, up to the chunk of size 0.
fn dechunk(mut body: &[u8]) -> Vec<u8> {
    let mut data = Vec::new();
    loop {
        let line_end = body
            .windows(2)
            .position(|w| w == b"\r\n")
            .unwrap_or_else(|| panic!("a chunk without its size line: {body:?}"));
        let line = String::from_utf8_lossy(&body[..line_end]);
        let size_hex = line.split(';').next().unwrap_or_default().trim();
        let size = usize::from_str_radix(size_hex, 16)
            .unwrap_or_else(|e| panic!("chunk size {size_hex:?}: {e}"));
        if size == 0 {
            return data;
        }
        let start = line_end + 2;
        assert!(
            body.len() >= start + size,
            "a chunk of {size} bytes cut short"
        );
        data.extend_from_slice(&body[start..start + size]);
        body = body.get(start + size + 2..).unwrap_or_default();
    }
}

#[cfg(test)]
mod tests {
    use super::parse_response;

    #[test]
    fn a_chunked_body_is_decoded_and_a_plain_one_kept() {
        let chunked = b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\n\r\n7\r\n{\"a\":1,\r\n6;x=y\r\n\"b\":2}\r\n0\r\n\r\n";
        assert_eq!(
            parse_response(chunked),
            (200, b"{\"a\":1,\"b\":2}".to_vec())
        );
        let plain = b"HTTP/1.1 404 Not Found\r\ncontent-length: 2\r\n\r\n{}";
        assert_eq!(parse_response(plain), (404, b"{}".to_vec()));
    }
}
