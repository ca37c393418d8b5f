//! `keyest router`: a Zenoh router for a cluster that spans containers or hosts, with an
//! optional read-only HTTP face for `curl`.
//!
//! Every role of a deployment connects to the router instead of to the learner, so workers,
//! robot agents and operators can come and go on any host without knowing where the learner
//! runs. It is Zenoh's own router (the same `mode: "router"` `zenohd` runs, with the same
//! config files: mutual TLS and access control from `keyest certs --roles router,...`);
//! `zenohd` 1.10 serves a deployment just as well where it is installed. What this command adds
//! is the HTTP face: `zenohd`'s REST plugin is a separately built shared library, while
//! `GET /keyest/<run>/metrics/latest` here is a Zenoh query answered by the learner, with no
//! second binary in the image. Only `GET` of keys under `keyest/` is served: nothing can be
//! put through it.

use crate::args::NetArgs;
use crate::metrics::query_json;
use anyhow::{Context, Result};
use clap::Args;
use keyest_net::NetConfig;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::Ordering;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct Router {
    /// Where it listens (default tcp/0.0.0.0:7447), other routers it connects to (e.g. the
    /// learner host's, from a worker host) and its Zenoh config (mutual TLS and access
    /// control from `keyest certs --roles router,...`).
    #[command(flatten)]
    net: NetArgs,
    /// Serve `GET /<key>` for keys under `keyest/` on this address (e.g. 127.0.0.1:8000):
    /// each request is a Zenoh query, the replies' JSON the response.
    #[arg(long, env = "KEYEST_HTTP")]
    http: Option<String>,
}

/// Where a router listens unless told.
const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7447";

/// The longest request head read (request line and headers), bytes.
const MAX_REQUEST_HEAD: usize = 8 * 1024;

pub fn router(a: Router) -> Result<()> {
    let stop = keyest_net::stop_on_signals()?;
    let mut net = NetConfig {
        listen: vec![DEFAULT_LISTEN.to_string()],
        ..Default::default()
    };
    a.net.apply(&mut net);
    let session = keyest_net::open_router(&net)?;
    tracing::info!("router {} listening on {:?}", session.zid(), net.listen);
    if let Some(addr) = &a.http {
        let listener =
            TcpListener::bind(addr).with_context(|| format!("binding the HTTP face to {addr}"))?;
        tracing::info!("HTTP: GET http://{addr}/keyest/<run>/metrics/latest");
        let session = session.clone();
        std::thread::Builder::new()
            .name("router-http".into())
            .spawn(move || {
                for conn in listener.incoming() {
                    match conn {
                        Ok(stream) => {
                            let session = session.clone();
                            // One short-lived thread per request: a slow client holds only its own.
                            let _ = std::thread::Builder::new()
                                .name("router-http-conn".into())
                                .spawn(move || {
                                    if let Err(e) = serve_http(stream, &session) {
                                        tracing::debug!("HTTP request: {e}");
                                    }
                                });
                        }
                        Err(e) => tracing::warn!("HTTP accept: {e}"),
                    }
                }
            })?;
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(200));
    }
    tracing::info!("router: stopping");
    Ok(())
}

/// An HTTP response: status line, content type and body.
#[derive(Debug, PartialEq)]
pub struct Response {
    pub status: &'static str,
    pub body: String,
}

impl Response {
    fn error(status: &'static str, message: impl Into<String>) -> Self {
        let body = serde_json::json!({ "error": message.into() }).to_string();
        Self { status, body }
    }
}

/// The Zenoh key a request head asks for, or the response that refuses it.
pub fn key_of_request(head: &str) -> Result<String, Response> {
    let line = head.lines().next().unwrap_or("");
    let mut parts = line.split_whitespace();
    let (Some(method), Some(target)) = (parts.next(), parts.next()) else {
        return Err(Response::error("400 Bad Request", "malformed request line"));
    };
    if method != "GET" {
        return Err(Response::error(
            "405 Method Not Allowed",
            format!("{method}: only GET is served"),
        ));
    }
    let key = target
        .split('?')
        .next()
        .unwrap_or("")
        .trim_start_matches('/');
    if !key.starts_with("keyest/") {
        return Err(Response::error(
            "404 Not Found",
            format!("{key:?}: only keys under keyest/ are served"),
        ));
    }
    if keyest_net::zenoh::key_expr::KeyExpr::try_from(key.to_string()).is_err() {
        return Err(Response::error(
            "400 Bad Request",
            format!("{key:?} is not a Zenoh key expression"),
        ));
    }
    Ok(key.to_string())
}

/// The body for the replies to a query: one reply's JSON as it is, several as an object by key.
pub fn body_of_replies(key: &str, replies: Vec<(String, String)>) -> Response {
    let parsed: Vec<(String, serde_json::Value)> = replies
        .into_iter()
        .map(|(k, b)| {
            let v = serde_json::from_str(&b).unwrap_or(serde_json::Value::String(b));
            (k, v)
        })
        .collect();
    match parsed.len() {
        0 => Response::error("404 Not Found", format!("no reply to {key}")),
        1 => Response {
            status: "200 OK",
            body: parsed[0].1.to_string(),
        },
        _ => Response {
            status: "200 OK",
            body: serde_json::Value::Object(parsed.into_iter().collect()).to_string(),
        },
    }
}

fn serve_http(stream: TcpStream, session: &keyest_net::zenoh::Session) -> Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut head = String::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line)? == 0 || line == "\r\n" || line == "\n" {
            break;
        }
        head.push_str(&line);
        if head.len() > MAX_REQUEST_HEAD {
            break;
        }
    }
    let response = if head.len() > MAX_REQUEST_HEAD {
        Response::error(
            "431 Request Header Fields Too Large",
            "request head over 8 KiB",
        )
    } else {
        match key_of_request(&head) {
            Ok(key) => match query_json(session, &key, 1) {
                Ok(replies) => body_of_replies(&key, replies),
                Err(e) => Response::error("502 Bad Gateway", e.to_string()),
            },
            Err(r) => r,
        }
    };
    let mut out = stream;
    write!(
        out,
        "HTTP/1.1 {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{}",
        response.status,
        response.body.len(),
        response.body
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_gets_of_keyest_keys_are_served() {
        let ok = key_of_request("GET /keyest/cluster/metrics/latest HTTP/1.1\r\nHost: x\r\n");
        assert_eq!(ok, Ok("keyest/cluster/metrics/latest".to_string()));
        let q = key_of_request("GET /keyest/cluster/metrics/latest?x=1 HTTP/1.1\r\n");
        assert_eq!(q, Ok("keyest/cluster/metrics/latest".to_string()));
        let put = key_of_request("PUT /keyest/cluster/weights HTTP/1.1\r\n").unwrap_err();
        assert!(put.status.starts_with("405"), "{put:?}");
        let other = key_of_request("GET /@/router/local HTTP/1.1\r\n").unwrap_err();
        assert!(other.status.starts_with("404"), "{other:?}");
        let bad = key_of_request("GET /keyest//x HTTP/1.1\r\n").unwrap_err();
        assert!(bad.status.starts_with("400"), "{bad:?}");
        let empty = key_of_request("").unwrap_err();
        assert!(empty.status.starts_with("400"), "{empty:?}");
    }

    #[test]
    fn one_reply_is_its_json_several_are_keyed_none_is_not_found() {
        let one = body_of_replies("k", vec![("k".into(), "{\"a\":1}".into())]);
        assert_eq!(one.status, "200 OK");
        assert_eq!(one.body, "{\"a\":1}");
        let two = body_of_replies(
            "k/*",
            vec![
                ("k/a".into(), "1".into()),
                ("k/b".into(), "not json".into()),
            ],
        );
        let v: serde_json::Value = serde_json::from_str(&two.body).unwrap();
        assert_eq!(v["k/a"], 1);
        assert_eq!(v["k/b"], "not json");
        assert!(body_of_replies("k", vec![]).status.starts_with("404"));
    }
}
