//! The zenoh transport of d3g's per-robot runtime: a [`ZenohLink`] carries one robot's
//! messages to and from its graph neighbours when every robot is its own OS process (on one
//! machine or several).
//!
//! - **Topology.** Each robot's zenoh session runs in peer mode with multicast scouting and
//!   gossip off; it listens on its own endpoint (`tcp/127.0.0.1:PORT` or any zenoh TCP
//!   endpoint) and connects only to its graph neighbours' endpoints, so that messages travel
//!   on graph edges and nowhere else (peers do not forward for each other).
//! - **Keys.** One key expression per directed edge: `d3g/<run-id>/<to>/<from>` carries
//!   [`Message::encode`] payloads; `…/<to>/<from>/hello` and `…/bye` carry the link's own
//!   start-up and shut-down handshakes. A robot subscribes to `d3g/<run-id>/<me>/**`.
//! - **Start-up.** [`ZenohLink::open`] says hello to every neighbour (repeated until it is
//!   answered) and returns once each neighbour has heard this robot and this robot has heard
//!   it; a neighbour that does not answer within the timeout is
//!   [`NetError::Unreachable`], naming the robot and its endpoint.
//! - **Shut-down.** [`Closer::close`] says bye to every neighbour and waits (with a
//!   deadline) for each neighbour's bye: a neighbour says bye only after its last round, so
//!   the last round's messages have arrived everywhere before a process exits.
//! - **Test hooks** (environment variables of the process, read by [`TestHooks::from_env`]):
//!   `D3G_TEST_DELAY_MS=MS` or `MS@ROUND` holds every arriving message (or those of one
//!   round) for MS milliseconds before the endpoint sees it (a per-link delay inside the
//!   transport); `D3G_TEST_FAULTS=duplicate,stale` sends every message twice and/or re-sends
//!   each neighbour the previous round's message after the current one; with
//!   `D3G_TEST_ROBOT=I` the hooks apply in robot I's process only.
//! - **A neighbour that dies.** Every robot holds a liveliness token
//!   `d3g/<run-id>/alive/<robot>`; when a neighbour's session goes away (its process was
//!   killed, its connection broke) the link reports it lost in the current round at once
//!   instead of waiting for the round's deadline — so the robots next to a dead one blame
//!   it, and everyone else hears their abort before their own deadline passes. A neighbour
//!   that is alive but silent is found by the endpoint's deadline.
//!
//! All networking of d3g lives in this crate; the library only knows the [`Link`] trait.

use d3g::runtime::{Link, Message, NetError};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

/// Where one robot runs and whom it talks to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkConfig {
    /// This robot.
    pub robot: usize,
    /// The zenoh endpoint this robot listens on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: String,
    /// Each neighbour and the endpoint it listens on.
    pub peers: Vec<(usize, String)>,
    /// Names the run: robots of different runs on one network do not hear each other.
    pub run_id: String,
    /// How long the start-up handshake may take.
    pub timeout: Duration,
    /// Fault injection for tests and benchmarks.
    pub hooks: TestHooks,
}

/// Faults injected inside the link (tests and `d3g bench processes`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TestHooks {
    /// Every arriving message is held this long before the endpoint sees it.
    pub delay: Duration,
    /// Only messages of this round are delayed (all when `None`).
    pub delay_round: Option<u64>,
    /// Send every message twice.
    pub duplicate: bool,
    /// After each message, send the same neighbour the previous round's message again.
    pub stale: bool,
}

impl TestHooks {
    /// The hooks set by `D3G_TEST_DELAY_MS` and `D3G_TEST_FAULTS` for robot `robot`
    /// (see the crate doc); with `D3G_TEST_ROBOT=I` they apply to robot I only.
    pub fn from_env(robot: usize) -> Result<TestHooks, String> {
        let mut h = TestHooks::default();
        if let Ok(v) = std::env::var("D3G_TEST_ROBOT") {
            let only: usize = v
                .trim()
                .parse()
                .map_err(|_| format!("D3G_TEST_ROBOT=`{v}`: expected a robot index"))?;
            if only != robot {
                return Ok(h);
            }
        }
        if let Ok(v) = std::env::var("D3G_TEST_DELAY_MS") {
            let (ms, round) = match v.split_once('@') {
                Some((ms, r)) => (ms, Some(r)),
                None => (v.as_str(), None),
            };
            let ms: f64 = ms
                .trim()
                .parse()
                .map_err(|_| format!("D3G_TEST_DELAY_MS=`{v}`: expected MS or MS@ROUND"))?;
            h.delay = Duration::from_secs_f64(ms.max(0.0) / 1e3);
            h.delay_round = match round {
                Some(r) => Some(
                    r.trim()
                        .parse()
                        .map_err(|_| format!("D3G_TEST_DELAY_MS=`{v}`: bad round"))?,
                ),
                None => None,
            };
        }
        if let Ok(v) = std::env::var("D3G_TEST_FAULTS") {
            for f in v.split(',').map(str::trim).filter(|f| !f.is_empty()) {
                match f {
                    "duplicate" => h.duplicate = true,
                    "stale" => h.stale = true,
                    other => {
                        return Err(format!(
                            "D3G_TEST_FAULTS: unknown fault `{other}` (expected duplicate, stale)"
                        ))
                    }
                }
            }
        }
        Ok(h)
    }

    fn delays(&self, msg: &Message) -> bool {
        !self.delay.is_zero() && self.delay_round.is_none_or(|r| r == msg.round)
    }
}

/// What the subscriber hands the link.
enum Incoming {
    Data(Instant, Message),
    Hello {
        from: usize,
        heard: bool,
        reply: bool,
    },
    Bye {
        from: usize,
    },
    Gone {
        robot: usize,
    },
}

/// What the link and its [`Closer`] share.
struct Shared {
    session: Session,
    robot: usize,
    run_id: String,
    neighbours: Vec<usize>,
    publishers: BTreeMap<usize, Publisher<'static>>,
    inbox: Mutex<Inbox>,
    _alive: zenoh::liveliness::LivelinessToken,
}

/// Arrivals not yet handed on, and what the handshakes learned.
struct Inbox {
    rx: Receiver<Incoming>,
    /// Data held back (delay hook) or read while waiting for a handshake.
    held: Vec<(Instant, Message)>,
    /// Neighbours this robot has heard.
    heard: BTreeSet<usize>,
    /// Neighbours that said they have heard this robot.
    acked: BTreeSet<usize>,
    /// Neighbours that said bye.
    byes: BTreeSet<usize>,
    /// Neighbours whose session went away.
    gone: BTreeSet<usize>,
}

/// One robot's link over zenoh (see the crate doc).
pub struct ZenohLink {
    shared: Arc<Shared>,
    hooks: TestHooks,
    last_sent: BTreeMap<usize, Message>,
    /// The round of the last message sent and when (the round being collected).
    round: Option<(u64, Instant)>,
}

/// Closes a link's session after its endpoint is done (see [`Closer::close`]).
pub struct Closer {
    shared: Arc<Shared>,
}

fn key(run: &str, to: usize, from: usize) -> String {
    format!("d3g/{run}/{to}/{from}")
}

/// A zenoh id for robot `robot` of run `run`: unique per robot and run, so that the link
/// can tell whether a neighbour's session is connected.
fn zenoh_id(run: &str, robot: usize) -> String {
    // FNV-1a of the run id.
    let mut h: u64 = 0xcbf29ce484222325;
    for b in run.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    let id: u128 = (1u128 << 120) | ((h as u128) << 32) | robot as u128;
    format!("{id:x}")
}

fn transport(what: &str, e: impl std::fmt::Display) -> NetError {
    NetError::Transport(format!("{what}: {e}"))
}

/// The zenoh configuration of one robot (peer mode, no scouting, explicit endpoints).
fn zenoh_config(cfg: &LinkConfig) -> Result<zenoh::Config, NetError> {
    let peers: Vec<String> = cfg.peers.iter().map(|(_, e)| e.clone()).collect();
    let json = serde_json_like(&cfg.listen, &peers, &zenoh_id(&cfg.run_id, cfg.robot));
    zenoh::Config::from_json5(&json).map_err(|e| transport("zenoh configuration", e))
}

fn quoted(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' | '\\' => {
                out.push('\\');
                out.push(c)
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn serde_json_like(listen: &str, peers: &[String], id: &str) -> String {
    let peers: Vec<String> = peers.iter().map(|p| quoted(p)).collect();
    format!(
        r#"{{
  id: {id},
  mode: "peer",
  listen: {{ endpoints: [{listen}], timeout_ms: 0, exit_on_failure: true }},
  connect: {{
    endpoints: [{peers}],
    timeout_ms: -1,
    exit_on_failure: false,
    retry: {{ period_init_ms: 50, period_max_ms: 400, period_increase_factor: 2 }},
  }},
  open: {{ return_conditions: {{ connect_scouted: false, declares: false }} }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  timestamping: {{ enabled: false }},
}}"#,
        id = quoted(id),
        listen = quoted(listen),
        peers = peers.join(", "),
    )
}

impl ZenohLink {
    /// Opens robot `cfg.robot`'s session, subscribes to its keys, and shakes hands with
    /// every neighbour (see the crate doc). Returns the link (for an
    /// [`Endpoint`](d3g::runtime::Endpoint)) and its [`Closer`].
    pub fn open(cfg: &LinkConfig) -> Result<(ZenohLink, Closer), NetError> {
        let started = Instant::now();
        let deadline = started + cfg.timeout;
        let config = zenoh_config(cfg)?;
        let session = zenoh::open(config).wait().map_err(|e| {
            transport(
                &format!(
                    "robot {} cannot open its session on {}",
                    cfg.robot, cfg.listen
                ),
                e,
            )
        })?;
        let (tx, rx) = channel();
        let me = cfg.robot;
        let prefix = format!("d3g/{}/{me}/", cfg.run_id);
        let sub_key = format!("{prefix}**");
        let gone_tx = Mutex::new(tx.clone());
        let tx: Mutex<Sender<Incoming>> = Mutex::new(tx);
        let parse_prefix = prefix.clone();
        session
            .declare_subscriber(sub_key)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let Some(rest) = key.strip_prefix(&parse_prefix) else {
                    return;
                };
                let mut parts = rest.split('/');
                let Some(from) = parts.next().and_then(|f| f.parse::<usize>().ok()) else {
                    return;
                };
                let bytes = sample.payload().to_bytes();
                let item = match parts.next() {
                    None => match Message::decode(&bytes) {
                        Ok(m) => Incoming::Data(Instant::now(), m),
                        Err(_) => return,
                    },
                    Some("hello") => Incoming::Hello {
                        from,
                        heard: bytes.first().is_some_and(|b| b & 1 != 0),
                        reply: bytes.first().is_some_and(|b| b & 2 != 0),
                    },
                    Some("bye") => Incoming::Bye { from },
                    Some(_) => return,
                };
                let _ = tx.lock().unwrap_or_else(|e| e.into_inner()).send(item);
            })
            .background()
            .wait()
            .map_err(|e| transport("cannot subscribe", e))?;
        let alive_prefix = format!("d3g/{}/alive/", cfg.run_id);
        let alive = session
            .liveliness()
            .declare_token(format!("{alive_prefix}{me}"))
            .wait()
            .map_err(|e| transport("cannot declare a liveliness token", e))?;
        session
            .liveliness()
            .declare_subscriber(format!("{alive_prefix}*"))
            .callback(move |sample| {
                if sample.kind() != zenoh::sample::SampleKind::Delete {
                    return;
                }
                let key = sample.key_expr().as_str();
                if let Some(robot) = key
                    .strip_prefix(&alive_prefix)
                    .and_then(|r| r.parse::<usize>().ok())
                {
                    let _ = gone_tx
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .send(Incoming::Gone { robot });
                }
            })
            .background()
            .wait()
            .map_err(|e| transport("cannot watch the neighbours' liveliness", e))?;
        let mut publishers = BTreeMap::new();
        for &(j, _) in &cfg.peers {
            let p = session
                .declare_publisher(key(&cfg.run_id, j, me))
                .congestion_control(CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(|e| transport("cannot declare a publisher", e))?;
            publishers.insert(j, p);
        }
        let mut neighbours: Vec<usize> = cfg.peers.iter().map(|(j, _)| *j).collect();
        neighbours.sort_unstable();
        let shared = Arc::new(Shared {
            session,
            robot: me,
            run_id: cfg.run_id.clone(),
            neighbours,
            publishers,
            inbox: Mutex::new(Inbox {
                rx,
                held: Vec::new(),
                heard: BTreeSet::new(),
                acked: BTreeSet::new(),
                byes: BTreeSet::new(),
                gone: BTreeSet::new(),
            }),
            _alive: alive,
        });
        let link = ZenohLink {
            shared: shared.clone(),
            hooks: cfg.hooks.clone(),
            last_sent: BTreeMap::new(),
            round: None,
        };
        link.handshake(cfg, deadline)?;
        Ok((link, Closer { shared }))
    }

    /// Hello until every neighbour has been heard and has heard this robot.
    fn handshake(&self, cfg: &LinkConfig, deadline: Instant) -> Result<(), NetError> {
        let s = &self.shared;
        let mut next_hello = Instant::now();
        loop {
            let (done, heard) = {
                let inbox = s.inbox.lock().unwrap_or_else(|e| e.into_inner());
                let done = s
                    .neighbours
                    .iter()
                    .all(|j| inbox.heard.contains(j) && inbox.acked.contains(j));
                (done, inbox.heard.clone())
            };
            if done {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                let (j, endpoint) = cfg
                    .peers
                    .iter()
                    .find(|(j, _)| !heard.contains(j))
                    .or_else(|| cfg.peers.first())
                    .cloned()
                    .expect("a neighbour is missing");
                let connected = s
                    .session
                    .info()
                    .peers_zid()
                    .wait()
                    .any(|z| z.to_string() == zenoh_id(&cfg.run_id, j));
                let reason = if connected {
                    format!(
                        "connected, but no answer to hello within {} ms (another run or scenario?)",
                        cfg.timeout.as_millis()
                    )
                } else {
                    format!(
                        "no zenoh session within {} ms (nobody listening there?)",
                        cfg.timeout.as_millis()
                    )
                };
                return Err(NetError::Unreachable {
                    robot: j,
                    endpoint,
                    reason,
                });
            }
            if now >= next_hello {
                for &j in &s.neighbours {
                    let heard_j = heard.contains(&j);
                    self.hello(j, heard_j, false);
                }
                next_hello = now + Duration::from_millis(50);
            }
            let until = deadline.min(next_hello);
            self.pump(until)?;
        }
    }

    /// A hello (`reply`: the answer to one, which is not answered): bit 0 of the payload
    /// says whether this robot has heard `to`, bit 1 that it is a reply.
    fn hello(&self, to: usize, heard: bool, reply: bool) {
        let s = &self.shared;
        let _ = s
            .session
            .put(
                format!("{}/hello", key(&s.run_id, to, s.robot)),
                vec![heard as u8 | (reply as u8) << 1],
            )
            .congestion_control(CongestionControl::Block)
            .wait();
    }

    /// Reads what arrives until `until` (or the first data message), answering hellos and
    /// noting byes; data goes to `held`. Returns whether data arrived.
    fn pump(&self, until: Instant) -> Result<bool, NetError> {
        let s = &self.shared;
        let mut inbox = s.inbox.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            let wait = until.saturating_duration_since(Instant::now());
            let item = match inbox.rx.recv_timeout(wait) {
                Ok(item) => item,
                Err(RecvTimeoutError::Timeout) => return Ok(false),
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(NetError::Transport("the zenoh session closed".into()))
                }
            };
            match item {
                Incoming::Data(at, m) => {
                    let due = if self.hooks.delays(&m) {
                        at + self.hooks.delay
                    } else {
                        at
                    };
                    inbox.held.push((due, m));
                    return Ok(true);
                }
                Incoming::Hello { from, heard, reply } => {
                    if s.neighbours.binary_search(&from).is_err() {
                        continue;
                    }
                    inbox.heard.insert(from);
                    if heard {
                        inbox.acked.insert(from);
                    }
                    // Answer every request at once (also during the rounds, for a
                    // neighbour still shaking hands); replies are not answered.
                    if !reply {
                        drop(inbox);
                        self.hello(from, true, true);
                        inbox = s.inbox.lock().unwrap_or_else(|e| e.into_inner());
                    }
                }
                Incoming::Bye { from } => {
                    inbox.byes.insert(from);
                }
                Incoming::Gone { robot } => {
                    if s.neighbours.binary_search(&robot).is_ok() {
                        inbox.gone.insert(robot);
                        return Ok(false);
                    }
                }
            }
        }
    }

    /// The held message due first, if it is due by now.
    fn take_due(&self) -> Option<Message> {
        let mut inbox = self.shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        let k = (0..inbox.held.len()).min_by_key(|&k| inbox.held[k].0)?;
        (inbox.held[k].0 <= now).then(|| inbox.held.remove(k).1)
    }

    /// A neighbour whose session went away and whose messages have all been handed on.
    fn first_gone(&self) -> Option<usize> {
        let inbox = self.shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
        inbox
            .gone
            .iter()
            .copied()
            .find(|&j| !inbox.held.iter().any(|(_, m)| m.from == j))
    }

    fn next_due(&self) -> Option<Instant> {
        let inbox = self.shared.inbox.lock().unwrap_or_else(|e| e.into_inner());
        inbox.held.iter().map(|h| h.0).min()
    }

    fn publish(&self, msg: &Message) -> Result<(), NetError> {
        let s = &self.shared;
        let bytes = msg.encode();
        let r = match s.publishers.get(&msg.to) {
            Some(p) => p.put(bytes).wait(),
            // Not a neighbour: nobody connected should be subscribed; the receiver's
            // endpoint refuses it if it arrives.
            None => s
                .session
                .put(key(&s.run_id, msg.to, s.robot), bytes)
                .congestion_control(CongestionControl::Block)
                .wait(),
        };
        r.map_err(|e| transport("cannot send", e))
    }
}

impl Link for ZenohLink {
    fn send(&mut self, msg: Message) -> Result<(), NetError> {
        if self.round.is_none_or(|(r, _)| r != msg.round) {
            self.round = Some((msg.round, Instant::now()));
        }
        self.publish(&msg)?;
        if self.hooks.duplicate {
            self.publish(&msg)?;
        }
        if self.hooks.stale {
            if let Some(old) = self.last_sent.get(&msg.to) {
                self.publish(old)?;
            }
            self.last_sent.insert(msg.to, msg);
        }
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<Message>, NetError> {
        loop {
            if let Some(m) = self.take_due() {
                return Ok(Some(m));
            }
            if let Some(robot) = self.first_gone() {
                let (round, since) = self.round.unwrap_or((0, Instant::now()));
                return Err(NetError::Lost {
                    robot,
                    round,
                    timeout_ms: since.elapsed().as_millis() as u64,
                });
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let until = self.next_due().map_or(deadline, |d| d.min(deadline));
            self.pump(until.max(now))?;
        }
    }
}

impl Closer {
    /// Says bye to every neighbour and waits until each has said bye (it has finished its
    /// last round, so everything this robot sent has arrived) or `deadline` passes, then
    /// closes the session. `skip` (a neighbour known to be gone) is not waited for.
    /// Returns the neighbours that did not say bye in time.
    pub fn close(self, deadline: Instant, skip: Option<usize>) -> Vec<usize> {
        let s = &self.shared;
        for &j in &s.neighbours {
            let _ = s
                .session
                .put(format!("{}/bye", key(&s.run_id, j, s.robot)), vec![0u8])
                .congestion_control(CongestionControl::Block)
                .wait();
        }
        let missing = loop {
            let missing: Vec<usize> = {
                let inbox = s.inbox.lock().unwrap_or_else(|e| e.into_inner());
                s.neighbours
                    .iter()
                    .copied()
                    .filter(|j| {
                        !inbox.byes.contains(j) && !inbox.gone.contains(j) && Some(*j) != skip
                    })
                    .collect()
            };
            if missing.is_empty() || Instant::now() >= deadline {
                break missing;
            }
            // Data after the last round is not expected; answer hellos, note byes.
            let link = ZenohLink {
                shared: s.clone(),
                hooks: TestHooks::default(),
                last_sent: BTreeMap::new(),
                round: None,
            };
            if link
                .pump(deadline.min(Instant::now() + Duration::from_millis(50)))
                .is_err()
            {
                break missing;
            }
        };
        let _ = s.session.close().wait();
        missing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_differ_per_robot_and_run_and_have_no_leading_zero() {
        let a = zenoh_id("r", 0);
        assert_ne!(a, zenoh_id("r", 1));
        assert_ne!(a, zenoh_id("s", 0));
        assert!(a.starts_with('1') && a.len() == 31);
    }

    #[test]
    fn the_configuration_parses() {
        let cfg = LinkConfig {
            robot: 2,
            listen: "tcp/127.0.0.1:7447".into(),
            peers: vec![(1, "tcp/127.0.0.1:7448".into())],
            run_id: "t".into(),
            timeout: Duration::from_secs(1),
            hooks: TestHooks::default(),
        };
        zenoh_config(&cfg).unwrap();
    }
}
