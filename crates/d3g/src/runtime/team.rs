//! The in-process driver: every robot's agent on its own thread of this process, talking
//! through channel links that carry exactly what a network would (the same [`Endpoint`]
//! rules, the same messages). At most `Execution`'s thread count of agents compute at a
//! time; rounds are synchronous, so the results do not depend on it.

use super::endpoint::{Endpoint, Gate, Link, NetError, Place};
use super::message::Message;
use super::{agent_clock, Execution, Traffic};
use crate::graph::Graph;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// A link over in-process channels: one sender per robot of the team (only the
/// neighbours' are ever used by a correct agent; the endpoint checks the receiving side).
struct ChannelLink {
    to: Vec<Sender<Message>>,
    inbox: Receiver<Message>,
}

impl Link for ChannelLink {
    fn send(&mut self, msg: Message) -> Result<(), NetError> {
        match self.to.get(msg.to) {
            // A receiver that has finished or failed is found by the other side's deadline.
            Some(tx) => {
                let _ = tx.send(msg);
                Ok(())
            }
            None => Err(NetError::Transport(format!("no robot {}", msg.to))),
        }
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<Message>, NetError> {
        let wait = deadline.saturating_duration_since(Instant::now());
        match self.inbox.recv_timeout(wait) {
            Ok(m) => Ok(Some(m)),
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => Ok(None),
        }
    }
}

/// How long an in-process agent waits for a neighbour before declaring it lost: only a
/// bug (a panicking agent) can make a neighbour silent here, so the deadline is generous.
pub const IN_PROCESS_TIMEOUT: Duration = Duration::from_secs(3600);

/// What a team run gives back: each robot's result and what each robot sent.
pub struct TeamRun<R> {
    /// Robot i's result.
    pub results: Vec<R>,
    /// Robot i's traffic.
    pub traffic: Vec<Traffic>,
}

impl<R> TeamRun<R> {
    /// Everyone's traffic added up; rounds are the team's (every robot runs the same).
    pub fn total_traffic(&self) -> Traffic {
        let mut t = Traffic::default();
        for r in &self.traffic {
            t.messages += r.messages;
            t.bytes += r.bytes;
            t.consensus_messages += r.consensus_messages;
            t.rounds = t.rounds.max(r.rounds);
        }
        t
    }
}

/// The places of every robot of `graph` (neighbours, team size, diameter computed once).
pub fn places(graph: &Graph) -> Vec<Place> {
    let diameter = graph.diameter();
    (0..graph.len())
        .map(|i| Place {
            robot: i,
            neighbours: graph.neighbours(i).to_vec(),
            robots: graph.len(),
            diameter,
        })
        .collect()
}

/// Runs `agent(i, endpoint)` for every robot of `graph` on its own thread and returns
/// what each returned. An agent that panics is reported as a lost robot to the others
/// (they stop with [`NetError::Aborted`]) and the panic is resumed here. While the
/// [`agent_clock`] runs on the calling thread, each robot's compute time is added to it.
pub fn run_in_process<R: Send>(
    graph: &Graph,
    exec: Execution,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError> + Sync,
) -> TeamRun<Result<R, NetError>> {
    run_in_process_led(graph, exec, |ep| agent(0, ep), |i, ep| agent(i, ep))
}

/// [`run_in_process`] with robot 0's agent `lead` on the calling thread (so that it may
/// hold what cannot cross threads, e.g. a progress observer) and robots 1.. on threads.
pub fn run_in_process_led<R: Send>(
    graph: &Graph,
    exec: Execution,
    lead: impl FnOnce(&mut Endpoint) -> Result<R, NetError>,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError> + Sync,
) -> TeamRun<Result<R, NetError>> {
    let m = graph.len();
    let gate = Gate::new(exec.threads());
    let (senders, receivers): (Vec<_>, Vec<_>) = (0..m).map(|_| channel::<Message>()).unzip();
    let mut links: Vec<(Place, ChannelLink)> = receivers
        .into_iter()
        .zip(places(graph))
        .map(|(inbox, place)| {
            let link = ChannelLink {
                to: senders.clone(),
                inbox,
            };
            (place, link)
        })
        .collect();
    drop(senders);
    let endpoint = |(place, link): (Place, ChannelLink)| {
        Endpoint::new(
            place,
            Box::new(link),
            IN_PROCESS_TIMEOUT,
            Some(gate.clone()),
        )
    };
    let agent = &agent;
    let outcomes: Vec<(Result<R, NetError>, Traffic, f64)> = std::thread::scope(|scope| {
        let rest: Vec<(Place, ChannelLink)> = links.drain(1.min(m)..).collect();
        let handles: Vec<_> = rest
            .into_iter()
            .map(|(place, link)| {
                let gate = gate.clone();
                std::thread::Builder::new()
                    .name(format!("robot-{}", place.robot))
                    .spawn_scoped(scope, move || {
                        let i = place.robot;
                        let mut ep =
                            Endpoint::new(place, Box::new(link), IN_PROCESS_TIMEOUT, Some(gate));
                        let r = guarded(&mut ep, |ep| agent(i, ep));
                        finished(r, &ep)
                    })
                    .expect("spawn an agent thread")
            })
            .collect();
        let mut out = Vec::with_capacity(m);
        if let Some(first) = links.pop() {
            let mut ep = endpoint(first);
            let r = guarded(&mut ep, lead);
            out.push(finished(r, &ep));
        }
        for h in handles {
            match h.join() {
                Ok(v) => out.push(v),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        out
    });
    let compute: Vec<f64> = outcomes.iter().map(|o| o.2).collect();
    agent_clock::record(&compute);
    let (results, traffic) = outcomes.into_iter().map(|(r, t, _)| (r, t)).unzip();
    TeamRun { results, traffic }
}

/// Runs an agent; if it panics, tells its neighbours (so that they stop instead of waiting
/// for it) and resumes the panic.
fn guarded<R>(
    ep: &mut Endpoint,
    agent: impl FnOnce(&mut Endpoint) -> Result<R, NetError>,
) -> Result<R, NetError> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| agent(ep))) {
        Ok(r) => r,
        Err(panic) => {
            let i = ep.robot();
            ep.abort(&NetError::Transport(format!("robot {i} panicked")));
            std::panic::resume_unwind(panic)
        }
    }
}

/// An agent's result with what its endpoint sent and its compute time.
fn finished<R>(r: Result<R, NetError>, ep: &Endpoint) -> (Result<R, NetError>, Traffic, f64) {
    (r, ep.traffic().clone(), ep.times().0)
}

/// The first error of a team run, preferring the one that names the lost robot first-hand.
pub fn first_error<R>(results: &[Result<R, NetError>]) -> Option<NetError> {
    let errors: Vec<&NetError> = results.iter().filter_map(|r| r.as_ref().err()).collect();
    errors
        .iter()
        .find(|e| !matches!(e, NetError::Aborted { .. }))
        .or(errors.first())
        .map(|e| (*e).clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::GraphKind;
    use crate::runtime::Kind;

    #[test]
    fn rounds_deliver_in_neighbour_order_and_count_traffic() {
        let g = Graph::build(&GraphKind::Path, 4, &[]).unwrap();
        for exec in [Execution::Sequential, Execution::Threads(3)] {
            let run = run_in_process(&g, exec, |i, ep| {
                let got = ep.exchange(Kind::States, &[i as f64; 2])?;
                let max = ep.max(i as f64 * 10.0)?;
                let all = ep.gather(&[i as f64, -(i as f64)])?;
                Ok((got, max, all))
            });
            for (i, r) in run.results.iter().enumerate() {
                let (got, max, all) = r.as_ref().unwrap();
                let want: Vec<Vec<f64>> =
                    g.neighbours(i).iter().map(|&j| vec![j as f64; 2]).collect();
                assert_eq!(got, &want);
                assert_eq!(*max, 30.0);
                assert_eq!(all.len(), 4);
                assert_eq!(all[3], vec![3.0, -3.0]);
            }
            let t = run.total_traffic();
            // 6 directed edges; 1 states round + 3 max rounds + 3 gather rounds.
            assert_eq!(t.messages, 6 * 7);
            assert_eq!(t.consensus_messages, 6 * 6);
            assert_eq!(t.rounds, 7);
        }
    }

    #[test]
    fn nan_wins_the_max_consensus() {
        let g = Graph::build(&GraphKind::Path, 3, &[]).unwrap();
        let run = run_in_process(&g, Execution::Sequential, |i, ep| {
            ep.max(if i == 2 { f64::NAN } else { 1.0 })
        });
        assert!(run.results.iter().all(|r| r.as_ref().unwrap().is_nan()));
    }

    #[test]
    fn an_agent_that_fails_stops_everyone_with_its_name() {
        let g = Graph::build(&GraphKind::Path, 4, &[]).unwrap();
        let run = run_in_process(&g, Execution::Threads(2), |i, ep| {
            ep.exchange(Kind::States, &[1.0])?;
            if i == 1 {
                let e = NetError::Transport("robot 1 gave up".into());
                ep.abort(&e);
                return Err(e);
            }
            // A robot two hops away may complete the round robot 1 left; the next one not.
            ep.exchange(Kind::States, &[2.0])?;
            ep.exchange(Kind::States, &[3.0])?;
            Ok(())
        });
        for (i, r) in run.results.iter().enumerate() {
            match r {
                Err(NetError::Aborted { robot, .. }) => assert_eq!(*robot, 1, "robot {i}"),
                Err(NetError::Transport(_)) => assert_eq!(i, 1),
                other => panic!("robot {i}: {other:?}"),
            }
        }
    }
}
