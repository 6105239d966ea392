//! HTTPS for the daemon's HTTP server (`[http] tls_cert`, `tls_key`; feature `tls`): the
//! certificate chain and key read once at start into an [`Acceptor`], and the [`Socket`] a
//! connection reads and writes, plain or TLS, both non-blocking.
//!
//! The TLS side is a `rustls` server connection driven by hand over the non-blocking socket:
//! a read moves what the socket has through the handshake and returns plaintext once there
//! is some (`WouldBlock` meanwhile), a write queues plaintext and sends what the socket
//! takes, and [`Socket::flush`] reports `WouldBlock` while encrypted bytes wait. A client that
//! speaks plain HTTP to a TLS port is told so in plain text ([`is_plain_http`]) and closed.

use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::Path;

/// The server's certificate and key, ready to accept connections; only made by
/// [`Acceptor::load`] in a build with the `tls` feature.
#[derive(Clone)]
pub struct Acceptor {
    #[cfg(feature = "tls")]
    config: std::sync::Arc<rustls::ServerConfig>,
    #[cfg(not(feature = "tls"))]
    _none: std::convert::Infallible,
}

impl std::fmt::Debug for Acceptor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Acceptor")
    }
}

impl Acceptor {
    /// Reads the PEM certificate chain (the server's first) and its PEM private key; the
    /// error says which file and what is wrong with it.
    #[cfg(feature = "tls")]
    pub fn load(cert: &Path, key: &Path) -> Result<Acceptor, String> {
        use rustls::pki_types::pem::PemObject;
        use rustls::pki_types::{CertificateDer, PrivateKeyDer};
        let read = |p: &Path| {
            roadctx_grammar::fsread::read_limited(p, 1 << 20)
                .map_err(|e| format!("`{}`: {e}", p.display()))
        };
        let cert_pem = read(cert)?;
        let certs = CertificateDer::pem_slice_iter(&cert_pem)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("`{}`: not a PEM certificate chain: {e}", cert.display()))?;
        if certs.is_empty() {
            return Err(format!(
                "`{}`: no `BEGIN CERTIFICATE` block in it",
                cert.display()
            ));
        }
        let key_der = PrivateKeyDer::from_pem_slice(&read(key)?)
            .map_err(|e| format!("`{}`: not a PEM private key: {e}", key.display()))?;
        let config = rustls::ServerConfig::builder_with_provider(provider())
            .with_safe_default_protocol_versions()
            .map_err(|e| format!("tls: {e}"))?
            .with_no_client_auth()
            .with_single_cert(certs, key_der)
            .map_err(|e| {
                format!(
                    "`{}` and `{}` do not make a certificate and its key: {e}",
                    cert.display(),
                    key.display()
                )
            })?;
        Ok(Acceptor {
            config: std::sync::Arc::new(config),
        })
    }

    /// Without the `tls` feature there is no HTTPS: the error says how to get it.
    #[cfg(not(feature = "tls"))]
    pub fn load(_cert: &Path, _key: &Path) -> Result<Acceptor, String> {
        Err(
            "`[http] tls_cert` is set but this build has no TLS; rebuild with `--features tls`"
                .into(),
        )
    }

    /// A server-side socket for an accepted connection.
    pub fn accept(&self, tcp: TcpStream) -> io::Result<Socket> {
        #[cfg(feature = "tls")]
        {
            let conn = rustls::ServerConnection::new(self.config.clone())
                .map_err(|e| io::Error::other(e.to_string()))?;
            Ok(Socket::Tls(Box::new(TlsSocket {
                conn,
                tcp,
                sniffed: false,
                plain: false,
            })))
        }
        #[cfg(not(feature = "tls"))]
        {
            let _ = tcp;
            match self._none {}
        }
    }
}

/// rustls with ring as its only crypto provider (not aws-lc-rs: a long C build with cmake);
/// rustls 0.23.48 deprecates ring's provider only for lacking post-quantum key exchange.
#[cfg(feature = "tls")]
#[allow(deprecated)]
pub fn provider() -> std::sync::Arc<rustls::crypto::CryptoProvider> {
    std::sync::Arc::new(rustls::crypto::ring::default_provider())
}

/// One connection's byte stream.
pub enum Socket {
    /// Plain HTTP.
    Plain(TcpStream),
    /// HTTPS.
    #[cfg(feature = "tls")]
    Tls(Box<TlsSocket>),
}

/// The error a TLS socket's read gives when the client spoke plain HTTP to it.
const PLAIN_HTTP: &str = "plain http on a tls port";

/// Whether a read error says the client sent plain HTTP to a TLS port (it then gets a plain
/// 400 that says so).
pub fn is_plain_http(e: &io::Error) -> bool {
    e.kind() == io::ErrorKind::InvalidData && e.to_string() == PLAIN_HTTP
}

impl Socket {
    /// Queues the end of the stream (TLS: a `close_notify` alert); [`Socket::flush`] sends it.
    pub fn finish(&mut self) {
        #[cfg(feature = "tls")]
        if let Socket::Tls(t) = self {
            if !t.plain {
                t.conn.send_close_notify();
            }
        }
    }

    /// Shuts the writing half of the TCP connection.
    #[allow(clippy::infallible_destructuring_match)] // one variant without the `tls` feature
    pub fn shutdown_write(&self) {
        let tcp = match self {
            Socket::Plain(s) => s,
            #[cfg(feature = "tls")]
            Socket::Tls(t) => &t.tcp,
        };
        let _ = tcp.shutdown(Shutdown::Write);
    }
}

impl Read for Socket {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Socket::Plain(s) => s.read(buf),
            #[cfg(feature = "tls")]
            Socket::Tls(t) => t.read(buf),
        }
    }
}

impl Write for Socket {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Socket::Plain(s) => s.write(buf),
            #[cfg(feature = "tls")]
            Socket::Tls(t) => t.write(buf),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match self {
            Socket::Plain(s) => s.flush(),
            #[cfg(feature = "tls")]
            Socket::Tls(t) => t.flush_tls(),
        }
    }
}

/// A rustls server connection over a non-blocking TCP stream.
#[cfg(feature = "tls")]
pub struct TlsSocket {
    conn: rustls::ServerConnection,
    tcp: TcpStream,
    /// Whether the first byte was looked at (a TLS handshake record starts with 0x16).
    sniffed: bool,
    /// The client spoke plain HTTP: the refusal goes out unencrypted.
    plain: bool,
}

#[cfg(feature = "tls")]
impl TlsSocket {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if !self.sniffed {
            let mut first = [0u8; 1];
            match self.tcp.peek(&mut first)? {
                0 => return Ok(0),
                _ if first[0] != 0x16 => {
                    self.plain = true;
                    self.sniffed = true;
                    // what the client sent is read (and dropped): a socket closed with
                    // unread bytes resets, and the client might lose the refusal
                    let mut sink = [0u8; 1024];
                    for _ in 0..8 {
                        match self.tcp.read(&mut sink) {
                            Ok(n) if n > 0 => {}
                            _ => break,
                        }
                    }
                    return Err(io::Error::new(io::ErrorKind::InvalidData, PLAIN_HTTP));
                }
                _ => self.sniffed = true,
            }
        }
        if self.plain {
            return self.tcp.read(buf);
        }
        loop {
            match self.conn.reader().read(buf) {
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) => return Err(e),
            }
            // the handshake's answers go out before more is read
            self.flush_tls()?;
            if self.conn.read_tls(&mut self.tcp)? == 0 {
                return Ok(0);
            }
            if let Err(e) = self.conn.process_new_packets() {
                // the alert that tells the client why, as far as the socket takes it
                let _ = self.flush_tls();
                return Err(io::Error::new(io::ErrorKind::InvalidData, e.to_string()));
            }
        }
    }

    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.plain {
            return self.tcp.write(buf);
        }
        self.flush_tls()?;
        let n = self.conn.writer().write(buf)?;
        match self.flush_tls() {
            Err(e) if e.kind() != io::ErrorKind::WouldBlock => Err(e),
            _ => Ok(n),
        }
    }

    /// Sends the encrypted bytes waiting; `WouldBlock` while some are left.
    fn flush_tls(&mut self) -> io::Result<()> {
        while self.conn.wants_write() {
            if self.conn.write_tls(&mut self.tcp)? == 0 {
                return Err(io::ErrorKind::WriteZero.into());
            }
        }
        Ok(())
    }
}
