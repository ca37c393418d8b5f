//! The live view: a Foxglove WebSocket server (Foxglove's protocol, the SDK's server) that
//! serves a process's recording channels while it runs.
//!
//! The server runs on the SDK's own tokio threads. A role's thread that logs a message only
//! copies it into each subscribed client's bounded queue (1,024 messages, the oldest dropped
//! when full), so a slow or vanished client costs the logging thread nothing more than a copy,
//! and with no client subscribed a channel skips even the encoding. The server binds to
//! loopback unless an address says otherwise: anyone who can reach the port sees every channel.
//!
//! One process serves one port: roles in one process (`keyest up`) asking for the same
//! address share one server, so a single Foxglove connection shows all of them.

use crate::RecordError;
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use std::fmt;
use std::str::FromStr;
use std::sync::{Arc, Mutex, Weak};

/// Foxglove's default WebSocket port.
pub const DEFAULT_LIVE_PORT: u16 = 8765;

/// Where a live server listens: `HOST:PORT`, `[IPv6]:PORT`, or a bare `PORT` on loopback.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct LiveAddr {
    pub host: String,
    pub port: u16,
}

impl Default for LiveAddr {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            port: DEFAULT_LIVE_PORT,
        }
    }
}

impl LiveAddr {
    /// Whether the address is reachable only from this machine.
    pub fn is_loopback(&self) -> bool {
        matches!(self.host.as_str(), "localhost" | "::1") || self.host.starts_with("127.")
    }
}

impl FromStr for LiveAddr {
    type Err = RecordError;
    fn from_str(s: &str) -> Result<Self, RecordError> {
        let bad = |why: &str| RecordError::LiveAddr(format!("{s:?}: {why} (HOST:PORT or PORT)"));
        let s = s.trim();
        let (host, port) = match s.rsplit_once(':') {
            Some((h, p)) if !h.contains(':') || (h.starts_with('[') && h.ends_with(']')) => {
                (h.trim_start_matches('[').trim_end_matches(']'), p)
            }
            Some(_) => return Err(bad("an IPv6 host needs brackets")),
            None => ("127.0.0.1", s),
        };
        if host.is_empty() || host.chars().any(|c| c.is_whitespace() || c == '/') {
            return Err(bad("no host"));
        }
        let port = port
            .parse::<u16>()
            .map_err(|_| bad("the port must be a number 0-65535"))?;
        Ok(Self {
            host: host.to_string(),
            port,
        })
    }
}

impl TryFrom<String> for LiveAddr {
    type Error = RecordError;
    fn try_from(s: String) -> Result<Self, RecordError> {
        s.parse()
    }
}

impl From<LiveAddr> for String {
    fn from(a: LiveAddr) -> String {
        a.to_string()
    }
}

impl fmt::Display for LiveAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// A running live server and the context whose channels it serves. Clones share the server;
/// the last one dropped stops it.
#[derive(Clone)]
pub struct Live(Arc<Inner>);

struct Inner {
    context: Arc<Context>,
    server: Mutex<Option<WebSocketServerHandle>>,
    requested: LiveAddr,
    port: u16,
}

/// Servers of this process by the address asked for (port 0, a fresh port, is never shared).
static SERVERS: Mutex<Vec<(LiveAddr, Weak<Inner>)>> = Mutex::new(Vec::new());

impl Live {
    /// Serves on `addr` (the server already serving it in this process, if any), advertising
    /// `name` to clients.
    pub fn serve(addr: &LiveAddr, name: &str) -> Result<Self, RecordError> {
        let mut servers = SERVERS.lock().unwrap_or_else(|p| p.into_inner());
        servers.retain(|(_, w)| w.strong_count() > 0);
        if addr.port != 0 {
            if let Some(inner) = servers
                .iter()
                .find(|(a, _)| a == addr)
                .and_then(|(_, w)| w.upgrade())
            {
                return Ok(Self(inner));
            }
        }
        let context = Context::new();
        let builder = WebSocketServer::new()
            .context(&context)
            .name(name)
            .bind(addr.host.clone(), addr.port);
        // The SDK starts its own runtime unless the calling thread is inside one, and blocking
        // on a runtime from within one panics: start from a thread of no runtime.
        let handle = std::thread::scope(|s| {
            s.spawn(|| builder.start_blocking())
                .join()
                .map_err(|_| "the server's start panicked".to_string())?
                .map_err(|e| e.to_string())
        })
        .map_err(|reason| RecordError::Serve {
            addr: addr.to_string(),
            reason,
        })?;
        let port = handle.port();
        if !addr.is_loopback() {
            tracing::warn!(
                "live view on {addr}: every channel is visible to anyone who can reach the port"
            );
        }
        tracing::info!(
            "live view: connect Foxglove to ws://{}:{port}",
            if addr.host == "0.0.0.0" {
                "127.0.0.1"
            } else {
                &addr.host
            }
        );
        let inner = Arc::new(Inner {
            context,
            server: Mutex::new(Some(handle)),
            requested: addr.clone(),
            port,
        });
        servers.push((addr.clone(), Arc::downgrade(&inner)));
        Ok(Self(inner))
    }

    /// The port it listens on (the one the OS chose for port 0).
    pub fn port(&self) -> u16 {
        self.0.port
    }

    /// The address it was asked to serve.
    pub fn addr(&self) -> &LiveAddr {
        &self.0.requested
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.0
            .server
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
            .map_or(0, |h| h.client_count())
    }

    pub(crate) fn context(&self) -> &Arc<Context> {
        &self.0.context
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        let handle = self
            .server
            .get_mut()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        if let Some(h) = handle {
            // Waiting blocks on the SDK's runtime: do it from a thread of none.
            let _ = std::thread::spawn(move || h.stop().wait_blocking()).join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_with_loopback_by_default() {
        let a: LiveAddr = "9000".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port), ("127.0.0.1", 9000));
        assert!(a.is_loopback());
        let a: LiveAddr = "0.0.0.0:8765".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port), ("0.0.0.0", 8765));
        assert!(!a.is_loopback());
        let a: LiveAddr = "[::1]:8765".parse().unwrap();
        assert_eq!(a.host, "::1");
        assert_eq!(a.to_string(), "[::1]:8765");
        for bad in ["", "host:", ":80", "host:99999", "::1:80", "a b:1", "x:y"] {
            let e = bad.parse::<LiveAddr>().unwrap_err().to_string();
            assert!(e.contains(&format!("{bad:?}")), "{bad}: {e}");
        }
    }
}
