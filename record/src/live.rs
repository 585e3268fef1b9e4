//! `--foxglove [ADDR:]PORT`: a recording's channels, live, over the Foxglove WebSocket
//! protocol (subprotocol `foxglove.websocket.v1`), so Foxglove (or Lichtblick) connects
//! to `ws://HOST:PORT` while a run is flying and shows what a recording would.
//!
//! - On connection the server sends `serverInfo` (no optional capabilities) and one
//!   `advertise` of every channel of a recording (`TOPICS`: Foxglove's
//!   schemas in protobuf, the schema a base64 `FileDescriptorSet`; Starling's own in
//!   JSON with their JSON schemas); a client `subscribe`s to channel ids and
//!   `unsubscribe`s by its subscription ids; each message then arrives as a binary
//!   Message Data frame (opcode 1, the subscription id as u32, the log time in ns as
//!   u64, both little-endian, then the message).
//! - `/world`, `/drones` and `/starling/episode` are latched: a client that subscribes
//!   mid-episode first gets the episode's scene, the drones' bodies and the start.
//! - Publishing never waits: `Live::publish` offers the message to the bounded queue
//!   ([`QUEUE`] messages) of each client subscribed to its channel and returns; each
//!   client's task sends from its queue at the pace its socket takes, through a send
//!   buffer of [`SEND_BUFFER`] bytes (a live view wants fresh data, not seconds of
//!   backlog). A client that reads too slowly (or not at all) loses the messages that
//!   find its queue full (counted in [`Live::dropped`]); the run never blocks on it.
//!   With no client connected, publishing costs one uncontended lock.
//!
//! The server runs on its own thread with its own single-threaded tokio runtime, off
//! the tick path.

use std::collections::HashMap;
use std::net::{SocketAddr, TcpListener as StdListener};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::{anyhow, Context};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::Message;

use crate::{pb, schemas, Topic, TOPICS};

/// The subprotocol spoken.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Messages held for each client that has not taken them yet.
pub const QUEUE: usize = 512;

/// The kernel send buffer of each client's socket (bytes).
pub const SEND_BUFFER: usize = 256 * 1024;

/// One published message.
#[derive(Debug)]
struct Frame {
    channel: u32,
    t_ns: u64,
    bytes: Vec<u8>,
}

/// What the publisher knows of a connected client.
struct Client {
    /// Bit c: subscribed to channel c.
    channels: AtomicU32,
    queue: mpsc::Sender<Arc<Frame>>,
}

struct Inner {
    clients: Mutex<Vec<Arc<Client>>>,
    latched: Mutex<HashMap<u32, Arc<Frame>>>,
    dropped: AtomicU64,
    addr: SocketAddr,
}

/// A live server (cheap to clone: every clone publishes to the same clients).
#[derive(Clone)]
pub struct Live {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Live {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Live({})", self.inner.addr)
    }
}

/// The channel id of a topic (its 1-based place in [`TOPICS`]).
fn channel_id(topic: Topic) -> u32 {
    TOPICS
        .iter()
        .position(|(t, _, _)| *t == topic)
        .map_or(0, |i| i as u32 + 1)
}

/// Whether a channel is latched (see the module docs).
fn latched(topic: Topic) -> bool {
    matches!(topic, Topic::World | Topic::Drones | Topic::Episode)
}

/// `[ADDR:]PORT` as a socket address; a bare port listens on 127.0.0.1 only.
pub fn parse_addr(s: &str) -> anyhow::Result<SocketAddr> {
    let full = if s.chars().all(|c| c.is_ascii_digit()) {
        format!("127.0.0.1:{s}")
    } else {
        s.to_string()
    };
    full.parse::<SocketAddr>().map_err(|e| {
        anyhow!("--foxglove {s:?}: {e}; expected PORT (on 127.0.0.1) or ADDR:PORT, e.g. 8765 or 127.0.0.1:8765")
    })
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Live {
    /// Listens on `addr` (`[ADDR:]PORT`, see [`parse_addr`]) and serves clients from a
    /// thread of its own until the process exits. Fails at once if it cannot listen.
    pub fn serve(addr: &str, name: &str) -> anyhow::Result<Live> {
        let want = parse_addr(addr)?;
        let std_listener =
            StdListener::bind(want).with_context(|| format!("--foxglove: listening on {want}"))?;
        std_listener
            .set_nonblocking(true)
            .context("--foxglove: non-blocking socket")?;
        let bound = std_listener
            .local_addr()
            .context("--foxglove: local address")?;
        let live = Live {
            inner: Arc::new(Inner {
                clients: Mutex::new(Vec::new()),
                latched: Mutex::new(HashMap::new()),
                dropped: AtomicU64::new(0),
                addr: bound,
            }),
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .build()
            .context("--foxglove: starting its runtime")?;
        let l = live.clone();
        let name = name.to_string();
        std::thread::Builder::new()
            .name("foxglove-ws".into())
            .spawn(move || {
                rt.block_on(async move {
                    let listener = match tokio::net::TcpListener::from_std(std_listener) {
                        Ok(x) => x,
                        Err(e) => return eprintln!("--foxglove: {e}"),
                    };
                    loop {
                        let Ok((stream, _)) = listener.accept().await else {
                            continue;
                        };
                        let _ = stream.set_nodelay(true);
                        let _ = socket2::SockRef::from(&stream).set_send_buffer_size(SEND_BUFFER);
                        tokio::spawn(client(stream, l.clone(), name.clone()));
                    }
                });
            })
            .context("--foxglove: starting its thread")?;
        Ok(live)
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.inner.addr
    }

    /// Messages dropped for clients that read too slowly, so far.
    pub fn dropped(&self) -> u64 {
        self.inner.dropped.load(Ordering::Relaxed)
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        lock(&self.inner.clients).len()
    }

    /// Waits (at most `limit`) until every client's queue is empty, so a run that ends
    /// does not cut off its last messages to viewers that keep up.
    pub fn drain(&self, limit: std::time::Duration) {
        let t = std::time::Instant::now();
        while t.elapsed() < limit {
            let busy = lock(&self.inner.clients)
                .iter()
                .any(|c| c.queue.capacity() < c.queue.max_capacity());
            if !busy {
                // The last message taken may still be on its way into the socket.
                std::thread::sleep(std::time::Duration::from_millis(50));
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// Publishes one message of `topic` with log time `t_ns` (never blocks).
    pub(crate) fn publish(&self, topic: Topic, t_ns: u64, bytes: &[u8]) {
        let channel = channel_id(topic);
        let bit = 1u32 << channel;
        let keep = latched(topic);
        let clients = lock(&self.inner.clients);
        let wanted = clients
            .iter()
            .any(|c| c.channels.load(Ordering::Relaxed) & bit != 0);
        if !keep && !wanted {
            return;
        }
        let f = Arc::new(Frame {
            channel,
            t_ns,
            bytes: bytes.to_vec(),
        });
        for c in clients.iter() {
            if c.channels.load(Ordering::Relaxed) & bit != 0
                && c.queue.try_send(Arc::clone(&f)).is_err()
            {
                self.inner.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
        drop(clients);
        if keep {
            lock(&self.inner.latched).insert(channel, f);
        }
    }
}

/// The `advertise` of every channel.
fn advertise() -> Value {
    let channels: Vec<Value> = TOPICS
        .iter()
        .map(|(t, name, schema)| {
            if t.is_foxglove() {
                json!({
                    "id": channel_id(*t),
                    "topic": name,
                    "encoding": "protobuf",
                    "schemaName": schema,
                    "schema": pb::base64(&pb::descriptor_set(schema)),
                    "schemaEncoding": "protobuf",
                })
            } else {
                json!({
                    "id": channel_id(*t),
                    "topic": name,
                    "encoding": "json",
                    "schemaName": schema,
                    "schema": schemas::json_schema(schema),
                    "schemaEncoding": "jsonschema",
                })
            }
        })
        .collect();
    json!({"op": "advertise", "channels": channels})
}

/// A Message Data frame.
fn message_data(subscription: u32, f: &Frame) -> Message {
    let mut b = Vec::with_capacity(13 + f.bytes.len());
    b.push(1u8);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&f.t_ns.to_le_bytes());
    b.extend_from_slice(&f.bytes);
    Message::binary(b)
}

fn status(level: u8, message: &str) -> Message {
    Message::text(json!({"op": "status", "level": level, "message": message}).to_string())
}

/// The handshake's subprotocol check: the client must offer [`SUBPROTOCOL`].
#[allow(clippy::result_large_err)] // tungstenite's callback type
fn choose_subprotocol(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(',').map(str::trim))
        .any(|p| p == SUBPROTOCOL);
    if !offered {
        let mut e = ErrorResponse::new(Some(format!(
            "this server speaks the Foxglove WebSocket protocol: offer the subprotocol {SUBPROTOCOL}"
        )));
        *e.status_mut() = StatusCode::BAD_REQUEST;
        return Err(e);
    }
    resp.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    Ok(resp)
}

/// What a client's text message asks for.
enum Ask {
    Subscribe(Vec<(u32, u32)>),
    Unsubscribe(Vec<u32>),
    Other(String),
}

fn parse_ask(text: &str) -> Ask {
    let Ok(v) = serde_json::from_str::<Value>(text) else {
        return Ask::Other("a text message that is not JSON".into());
    };
    match v["op"].as_str() {
        Some("subscribe") => Ask::Subscribe(
            v["subscriptions"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|s| {
                            let id = u32::try_from(s["id"].as_u64()?).ok()?;
                            let ch = u32::try_from(s["channelId"].as_u64()?).ok()?;
                            Some((id, ch))
                        })
                        .collect()
                })
                .unwrap_or_default(),
        ),
        Some("unsubscribe") => Ask::Unsubscribe(
            v["subscriptionIds"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|x| u32::try_from(x.as_u64()?).ok())
                        .collect()
                })
                .unwrap_or_default(),
        ),
        Some(op) => Ask::Other(format!("op {op:?} is not supported by this server")),
        None => Ask::Other("a message without an op".into()),
    }
}

async fn client(stream: tokio::net::TcpStream, live: Live, name: String) {
    let Ok(ws) = tokio_tungstenite::accept_hdr_async(stream, choose_subprotocol).await else {
        return;
    };
    let (mut tx, mut rx) = ws.split();
    let (queue_tx, mut queue) = mpsc::channel(QUEUE);
    let me = Arc::new(Client {
        channels: AtomicU32::new(0),
        queue: queue_tx,
    });
    lock(&live.inner.clients).push(Arc::clone(&me));
    serve_client(&mut tx, &mut rx, &mut queue, &me, &live, &name).await;
    lock(&live.inner.clients).retain(|c| !Arc::ptr_eq(c, &me));
}

type WsTx = futures_util::stream::SplitSink<
    tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>,
    Message,
>;
type WsRx =
    futures_util::stream::SplitStream<tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>>;

async fn serve_client(
    tx: &mut WsTx,
    rx: &mut WsRx,
    queue: &mut mpsc::Receiver<Arc<Frame>>,
    me: &Client,
    live: &Live,
    name: &str,
) {
    let info = json!({
        "op": "serverInfo", "name": name, "capabilities": [],
        "metadata": {}, "sessionId": format!("{}", std::process::id()),
    });
    if tx.send(Message::text(info.to_string())).await.is_err()
        || tx
            .send(Message::text(advertise().to_string()))
            .await
            .is_err()
    {
        return;
    }
    let n_channels = TOPICS.len() as u32;
    // channel id → subscription id
    let mut subs: HashMap<u32, u32> = HashMap::new();
    loop {
        tokio::select! {
            m = rx.next() => {
                let text = match m {
                    Some(Ok(Message::Text(t))) => t.to_string(),
                    Some(Ok(Message::Close(_))) | Some(Err(_)) | None => return,
                    Some(Ok(_)) => continue,
                };
                match parse_ask(&text) {
                    Ask::Subscribe(list) => {
                        for (id, ch) in list {
                            if ch == 0 || ch > n_channels {
                                let _ = tx.send(status(2, &format!("no channel {ch}"))).await;
                                continue;
                            }
                            if subs.values().any(|s| *s == id) {
                                let _ = tx
                                    .send(status(2, &format!("subscription id {id} is in use")))
                                    .await;
                                continue;
                            }
                            subs.insert(ch, id);
                            me.channels.fetch_or(1 << ch, Ordering::Relaxed);
                            let last = lock(&live.inner.latched).get(&ch).cloned();
                            if let Some(f) = last {
                                if tx.send(message_data(id, &f)).await.is_err() {
                                    return;
                                }
                            }
                        }
                    }
                    Ask::Unsubscribe(ids) => {
                        subs.retain(|_, s| !ids.contains(s));
                        let mask = subs.keys().fold(0u32, |m, ch| m | (1 << ch));
                        me.channels.store(mask, Ordering::Relaxed);
                    }
                    Ask::Other(why) => {
                        let _ = tx.send(status(1, &why)).await;
                    }
                }
            }
            f = queue.recv() => match f {
                Some(f) => {
                    // Unsubscribed since it was queued: skip.
                    if let Some(&id) = subs.get(&f.channel) {
                        if tx.send(message_data(id, &f)).await.is_err() {
                            return;
                        }
                    }
                }
                None => return,
            },
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn addresses_default_to_loopback_and_bad_ones_name_the_flag() {
        assert_eq!(parse_addr("8765").unwrap().to_string(), "127.0.0.1:8765");
        assert_eq!(
            parse_addr("0.0.0.0:9000").unwrap().to_string(),
            "0.0.0.0:9000"
        );
        let e = parse_addr("localhost:x").unwrap_err().to_string();
        assert!(e.contains("--foxglove") && e.contains("localhost:x"), "{e}");
    }

    #[test]
    fn message_data_is_opcode_subscription_time_payload() {
        let f = Frame {
            channel: 2,
            t_ns: 0x0102_0304_0506_0708,
            bytes: b"{}".to_vec(),
        };
        let Message::Binary(b) = message_data(7, &f) else {
            panic!()
        };
        assert_eq!(&b[..], &[1, 7, 0, 0, 0, 8, 7, 6, 5, 4, 3, 2, 1, b'{', b'}']);
    }

    #[test]
    fn every_channel_is_advertised_with_a_distinct_id() {
        let a = advertise();
        let ch = a["channels"].as_array().unwrap();
        assert_eq!(ch.len(), TOPICS.len());
        let mut ids: Vec<u64> = ch.iter().map(|c| c["id"].as_u64().unwrap()).collect();
        ids.dedup();
        assert_eq!(ids, (1..=TOPICS.len() as u64).collect::<Vec<_>>());
        let scene = pb::base64(&pb::descriptor_set("foxglove.SceneUpdate"));
        assert!(ch.iter().any(|c| c["topic"] == "/drones"
            && c["schemaName"] == "foxglove.SceneUpdate"
            && c["encoding"] == "protobuf"
            && c["schemaEncoding"] == "protobuf"
            && c["schema"] == scene.as_str()));
        assert!(ch.iter().any(|c| c["topic"] == "/starling/metrics"
            && c["encoding"] == "json"
            && c["schema"].as_str().unwrap().contains("metrics")));
    }
}
