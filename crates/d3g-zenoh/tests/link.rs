//! The zenoh link under d3g's endpoints: rounds over real sessions (threads of this test,
//! loopback TCP), injected duplicates and stale copies, a message from a robot that is not
//! a neighbour, an unreachable neighbour at start-up, and an endpoint over a scripted link.

use d3g::runtime::{Endpoint, Kind, Link, Message, NetError, Place};
use d3g_zenoh::{LinkConfig, TestHooks, ZenohLink};
use std::collections::VecDeque;
use std::net::TcpListener;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn free_ports(n: usize) -> Vec<u16> {
    let l: Vec<TcpListener> = (0..n)
        .map(|_| TcpListener::bind("127.0.0.1:0").unwrap())
        .collect();
    l.iter().map(|l| l.local_addr().unwrap().port()).collect()
}

fn ep(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Path graph 0 - 1 - 2.
fn path_place(i: usize) -> Place {
    let neighbours = match i {
        0 => vec![1],
        1 => vec![0, 2],
        _ => vec![1],
    };
    Place {
        robot: i,
        neighbours,
        robots: 3,
        diameter: 2,
    }
}

/// What [`program`] returns: the last states round, the max-consensus, the gather.
type Outcome = (Vec<Vec<f64>>, f64, Vec<Vec<f64>>);

/// A few rounds of every kind the solvers use.
fn program(ep: &mut Endpoint) -> Result<Outcome, NetError> {
    let i = ep.robot() as f64;
    let mut got = Vec::new();
    for r in 0..5 {
        got = ep.exchange(Kind::States, &[i, r as f64, i * 0.1 + r as f64])?;
    }
    let max = ep.max(i * 10.0 + 0.5)?;
    let all = ep.gather(&[i, -i])?;
    Ok((got, max, all))
}

#[test]
fn rounds_over_zenoh_ignore_duplicates_and_stale_copies() {
    let ports = free_ports(3);
    let results: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..3)
            .map(|i| {
                let ports = &ports;
                s.spawn(move || {
                    let place = path_place(i);
                    let cfg = LinkConfig {
                        robot: i,
                        listen: ep(ports[i]),
                        peers: place
                            .neighbours
                            .iter()
                            .map(|&j| (j, ep(ports[j])))
                            .collect(),
                        run_id: "faults".into(),
                        timeout: Duration::from_secs(10),
                        hooks: TestHooks {
                            duplicate: i == 1,
                            stale: i == 1,
                            ..TestHooks::default()
                        },
                    };
                    let (link, closer) = ZenohLink::open(&cfg).expect("handshake");
                    let mut e = Endpoint::new(place, Box::new(link), Duration::from_secs(10));
                    let r = program(&mut e).expect("rounds");
                    let dropped = e.dropped().clone();
                    drop(e);
                    let missing = closer.close(Instant::now() + Duration::from_secs(5), None);
                    (r, dropped, missing)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (i, ((got, max, all), dropped, missing)) in results.iter().enumerate() {
        let want: Vec<Vec<f64>> = path_place(i)
            .neighbours
            .iter()
            .map(|&j| vec![j as f64, 4.0, j as f64 * 0.1 + 4.0])
            .collect();
        assert_eq!(got, &want, "robot {i}");
        assert_eq!(*max, 20.5, "robot {i}");
        assert_eq!(
            all,
            &vec![vec![0.0, -0.0], vec![1.0, -1.0], vec![2.0, -2.0]]
        );
        assert!(missing.is_empty(), "robot {i}: no bye from {missing:?}");
        if i == 1 {
            assert_eq!(
                dropped.duplicate + dropped.stale,
                0,
                "robot 1 sent the faults"
            );
        } else {
            // Robot 1 sent every message twice and each again one round late.
            // 9 rounds: 9 second copies and 8 late re-sends, each a duplicate or (once its
            // round is over) stale; the last round's two may come after the endpoint is done.
            assert!(
                dropped.duplicate + dropped.stale >= 9 + 8 - 2,
                "{dropped:?}"
            );
        }
        assert_eq!(dropped.refused, 0);
    }
}

#[test]
fn a_message_from_a_non_neighbour_is_refused_and_counted() {
    let ports = free_ports(3);
    let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
    let dropped = std::thread::scope(|s| {
        let ports = &ports;
        // Robots 0 and 1 are neighbours (a two-robot team).
        let place = |i: usize| Place {
            robot: i,
            neighbours: vec![1 - i],
            robots: 2,
            diameter: 1,
        };
        let cfg = |i: usize| LinkConfig {
            robot: i,
            listen: ep(ports[i]),
            peers: vec![(1 - i, ep(ports[1 - i]))],
            run_id: "refuse".into(),
            timeout: Duration::from_secs(10),
            hooks: TestHooks::default(),
        };
        let zero = s.spawn(move || {
            let (link, closer) = ZenohLink::open(&cfg(0)).unwrap();
            let mut e = Endpoint::new(place(0), Box::new(link), Duration::from_secs(10));
            for r in 0..3 {
                e.exchange(Kind::States, &[r as f64]).unwrap();
            }
            let d = e.dropped().clone();
            drop(e);
            closer.close(Instant::now() + Duration::from_secs(5), None);
            d
        });
        let one = s.spawn(move || {
            let (link, closer) = ZenohLink::open(&cfg(1)).unwrap();
            let mut e = Endpoint::new(place(1), Box::new(link), Duration::from_secs(10));
            // Start the rounds once the intruder has spoken.
            go_rx.recv_timeout(Duration::from_secs(10)).unwrap();
            for r in 0..3 {
                e.exchange(Kind::States, &[r as f64]).unwrap();
            }
            drop(e);
            closer.close(Instant::now() + Duration::from_secs(5), None);
        });
        // An intruder, robot 2, connects to robot 0 and sends it a round-1 message.
        let mut config = zenoh::Config::default();
        let json = |v: &str| v.to_string();
        config.insert_json5("mode", &json("\"peer\"")).unwrap();
        config
            .insert_json5("connect/endpoints", &format!("[\"{}\"]", ep(ports[0])))
            .unwrap();
        config
            .insert_json5("listen/endpoints", &format!("[\"{}\"]", ep(ports[2])))
            .unwrap();
        config
            .insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        let session = zenoh::open(config).wait().unwrap();
        let publisher = session.declare_publisher("d3g/refuse/0/2").wait().unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        while !publisher.matching_status().wait().unwrap().matching() {
            assert!(
                Instant::now() < deadline,
                "robot 0's subscriber never showed"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let forged = Message {
            from: 2,
            to: 0,
            round: 1,
            kind: Kind::States,
            data: vec![666.0],
        };
        publisher.put(forged.encode()).wait().unwrap();
        go_tx.send(()).unwrap();
        one.join().unwrap();
        let d = zero.join().unwrap();
        session.close().wait().unwrap();
        d
    });
    assert_eq!(dropped.refused, 1, "{dropped:?}");
}

#[test]
fn an_unreachable_neighbour_is_named_within_the_timeout() {
    let ports = free_ports(2);
    let cfg = LinkConfig {
        robot: 0,
        listen: ep(ports[0]),
        peers: vec![(1, ep(ports[1]))],
        run_id: "unreachable".into(),
        timeout: Duration::from_millis(800),
        hooks: TestHooks::default(),
    };
    let t = Instant::now();
    let err = ZenohLink::open(&cfg)
        .err()
        .expect("nobody listens on robot 1's port");
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    match err {
        NetError::Unreachable {
            robot, endpoint, ..
        } => {
            assert_eq!(robot, 1);
            assert_eq!(endpoint, ep(ports[1]));
        }
        other => panic!("{other:?}"),
    }
    assert!(err_text(&cfg).contains(&format!("cannot reach robot 1 at {}", ep(ports[1]))));
}

fn err_text(cfg: &LinkConfig) -> String {
    ZenohLink::open(cfg)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default()
}

/// A link that delivers a fixed script of messages and swallows what is sent.
struct Scripted(VecDeque<Message>);

impl Link for Scripted {
    fn send(&mut self, _msg: Message) -> Result<(), NetError> {
        Ok(())
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<Message>, NetError> {
        let next = self.0.pop_front();
        if next.is_none() {
            // Nothing will come: wait out the deadline as a silent network would.
            std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
        }
        Ok(next)
    }
}

#[test]
fn an_endpoint_ignores_duplicates_and_stale_messages_and_refuses_strangers() {
    let msg = |from: usize, to: usize, round: u64, v: f64| Message {
        from,
        to,
        round,
        kind: Kind::States,
        data: vec![v],
    };
    // Robot 1 of a path 0 - 1 - 2 (of four robots: 3 is no neighbour).
    let script = vec![
        msg(0, 1, 1, 10.0),
        msg(0, 1, 1, 11.0), // duplicate of round 1
        msg(3, 1, 1, 30.0), // not a neighbour
        msg(2, 0, 1, 20.0), // addressed to someone else
        msg(2, 1, 2, 22.0), // early: round 2
        msg(2, 1, 2, 23.0), // duplicate of an early one
        msg(2, 1, 1, 21.0),
        msg(0, 1, 1, 12.0), // stale once round 2 runs
        msg(0, 1, 2, 13.0),
    ];
    let place = Place {
        robot: 1,
        neighbours: vec![0, 2],
        robots: 4,
        diameter: 3,
    };
    let mut e = Endpoint::new(
        place,
        Box::new(Scripted(script.into())),
        Duration::from_secs(1),
    );
    assert_eq!(
        e.exchange(Kind::States, &[1.0]).unwrap(),
        vec![vec![10.0], vec![21.0]]
    );
    assert_eq!(
        e.exchange(Kind::States, &[1.0]).unwrap(),
        vec![vec![13.0], vec![22.0]]
    );
    let d = e.dropped();
    assert_eq!((d.duplicate, d.stale, d.refused), (2, 1, 2), "{d:?}");
    // Nothing more comes: the neighbour is lost in round 3, named.
    match e.exchange(Kind::States, &[1.0]) {
        Err(NetError::Lost { robot, round, .. }) => assert_eq!((robot, round), (0, 3)),
        other => panic!("{other:?}"),
    }
}
