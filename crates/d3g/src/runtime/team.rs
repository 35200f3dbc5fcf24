//! The in-process drivers: every robot's agent talking through links that carry exactly
//! what a network would (the same [`Endpoint`] rules, the same messages). Sequentially,
//! the agents are fibers on the calling thread ([`super::fibers`]); with threads, each has
//! its own thread and at most `Execution`'s thread count of them compute at a time. Rounds
//! are synchronous, so the results do not depend on the driver.

use super::endpoint::{batch_complete, Endpoint, Link, NetError, Place};
use super::fibers::{self, Outcome};
use super::message::Message;
use super::{agent_clock, Execution, Traffic};
use crate::graph::Graph;
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The threaded team's post office and permits: every robot's inbox, and the permits of
/// the robots that may compute at once. A robot gives its permit back while it waits for
/// a round's messages; the sender that completes them queues it, and a permit given back
/// goes straight to the first robot queued. So a hand-over wakes one thread, the one that
/// runs next, instead of one per message and again for the permit.
struct Scheduler {
    state: Mutex<Schedule>,
    /// One per robot, all with `state`'s mutex: a robot sleeps on its own.
    wake: Vec<Condvar>,
}

struct Schedule {
    free: usize,
    queued: VecDeque<usize>,
    seats: Vec<Seat>,
}

/// One robot's place in the schedule.
#[derive(Default)]
struct Seat {
    inbox: Vec<Message>,
    /// Messages it sleeps until (0: it does not wait for messages).
    want: usize,
    /// It holds a permit (computing, or handed one and not yet awake).
    permit: bool,
}

impl Seat {
    fn has(&self, want: usize) -> bool {
        batch_complete(&self.inbox, want)
    }
}

impl Schedule {
    /// Robot j may go on: a free permit is its own (returns j, to be woken), else it
    /// queues for one.
    fn ready(&mut self, j: usize) -> Option<usize> {
        if self.free > 0 {
            self.free -= 1;
            self.seats[j].permit = true;
            Some(j)
        } else {
            self.queued.push_back(j);
            None
        }
    }

    /// Robot i gives its permit back: to the first robot queued (returned, to be woken),
    /// else to the free ones.
    fn release(&mut self, i: usize) -> Option<usize> {
        if !std::mem::take(&mut self.seats[i].permit) {
            return None;
        }
        let next = self.queued.pop_front();
        match next {
            Some(j) => self.seats[j].permit = true,
            None => self.free += 1,
        }
        next
    }
}

impl Scheduler {
    fn new(robots: usize, permits: usize) -> Self {
        Scheduler {
            state: Mutex::new(Schedule {
                free: permits.max(1),
                queued: VecDeque::new(),
                seats: (0..robots).map(|_| Seat::default()).collect(),
            }),
            wake: (0..robots).map(|_| Condvar::new()).collect(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Schedule> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Wakes robot j (after the lock is released, so that it does not wake into it).
    fn wake(&self, j: Option<usize>) {
        if let Some(j) = j {
            self.wake[j].notify_one();
        }
    }

    /// Robot i's first permit, before it computes anything.
    fn enter(&self, i: usize) {
        let mut s = self.lock();
        s.ready(i);
        while !s.seats[i].permit {
            s = self.wake[i].wait(s).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Robot i has finished (or failed): its permit goes on.
    fn leave(&self, i: usize) {
        let next = self.lock().release(i);
        self.wake(next);
    }

    /// Delivers `msg`; its receiver is queued once it has what it waits for (or an abort).
    fn post(&self, msg: Message) {
        let j = msg.to;
        let mut s = self.lock();
        let seat = &mut s.seats[j];
        seat.inbox.push(msg);
        let mut next = None;
        if seat.want > 0 && seat.has(seat.want) {
            seat.want = 0;
            next = s.ready(j);
        }
        drop(s);
        self.wake(next);
    }

    /// Robot i (holding a permit) waits until `want` messages are there, an abort is, or
    /// `deadline` has passed, without its permit meanwhile; returns with a permit and
    /// whatever arrived.
    fn wait(&self, i: usize, want: usize, deadline: Instant) -> Vec<Message> {
        let want = want.max(1);
        let mut s = self.lock();
        let next = s.release(i);
        if s.seats[i].has(want) {
            s.ready(i);
        } else {
            s.seats[i].want = want;
        }
        drop(s);
        self.wake(next);
        let mut s = self.lock();
        while !s.seats[i].permit {
            let now = Instant::now();
            if s.seats[i].want == 0 {
                s = self.wake[i].wait(s).unwrap_or_else(|e| e.into_inner());
            } else if now >= deadline {
                // Waited long enough: queue for a permit to report what is there.
                s.seats[i].want = 0;
                s.ready(i);
            } else {
                s = self.wake[i]
                    .wait_timeout(s, deadline - now)
                    .unwrap_or_else(|e| e.into_inner())
                    .0;
            }
        }
        std::mem::take(&mut s.seats[i].inbox)
    }
}

/// Gives robot i's permit back when its thread is done with the agent (also when it
/// panicked), so that the others go on.
struct Seated<'a>(&'a Scheduler, usize);

impl Drop for Seated<'_> {
    fn drop(&mut self) {
        self.0.leave(self.1);
    }
}

/// Robot `robot`'s link on threads: posts into the team's inboxes, waits on its own.
struct ThreadLink {
    robot: usize,
    post: Arc<Scheduler>,
    /// Taken from the inbox but not handed out yet ([`Link::recv`] gives one at a time).
    pending: VecDeque<Message>,
}

impl Link for ThreadLink {
    fn send(&mut self, msg: Message) -> Result<(), NetError> {
        if msg.to >= self.post.wake.len() {
            return Err(NetError::Transport(format!("no robot {}", msg.to)));
        }
        // A receiver that has finished or failed is found by the other side's deadline.
        self.post.post(msg);
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<Message>, NetError> {
        if self.pending.is_empty() {
            self.pending.extend(self.post.wait(self.robot, 1, deadline));
        }
        Ok(self.pending.pop_front())
    }

    fn recv_batch(&mut self, want: usize, deadline: Instant) -> Result<Vec<Message>, NetError> {
        if !self.pending.is_empty() {
            return Ok(self.pending.drain(..).collect());
        }
        Ok(self.post.wait(self.robot, want, deadline))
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

/// Runs `agent(i, endpoint)` for every robot of `graph` (sequentially: one fiber each on
/// this thread; with threads: one thread each) and returns what each returned. An agent
/// that panics is reported as a lost robot to the others (they stop with
/// [`NetError::Aborted`]) and the panic is resumed here. While the [`agent_clock`] runs on
/// the calling thread, each robot's compute time is added to it.
pub fn run_in_process<R: Send>(
    graph: &Graph,
    exec: Execution,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError> + Sync,
) -> TeamRun<Result<R, NetError>> {
    run_in_process_led(graph, exec, |ep| agent(0, ep), |i, ep| agent(i, ep))
}

/// [`run_in_process`] with robot 0's agent `lead` on the calling thread (so that it may
/// hold what cannot cross threads, e.g. a progress observer).
pub fn run_in_process_led<R: Send>(
    graph: &Graph,
    exec: Execution,
    lead: impl FnOnce(&mut Endpoint) -> Result<R, NetError>,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError> + Sync,
) -> TeamRun<Result<R, NetError>> {
    let outcomes = match exec {
        Execution::Sequential => on_fibers(graph, lead, agent),
        Execution::Threads(n) => on_threads(graph, n, lead, agent),
    };
    let compute: Vec<f64> = outcomes.iter().map(|o| o.2).collect();
    agent_clock::record(&compute);
    let (results, traffic) = outcomes.into_iter().map(|(r, t, _)| (r, t)).unzip();
    TeamRun { results, traffic }
}

/// Every robot a fiber on this thread, one computing at a time.
fn on_fibers<R>(
    graph: &Graph,
    lead: impl FnOnce(&mut Endpoint) -> Result<R, NetError>,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError>,
) -> Vec<Outcome<R>> {
    let lead = |ep: &mut Endpoint| {
        let r = guarded(ep, lead);
        finished(r, ep)
    };
    let agent = |i: usize, ep: &mut Endpoint| {
        let r = guarded(ep, |ep| agent(i, ep));
        finished(r, ep)
    };
    fibers::run(places(graph), IN_PROCESS_TIMEOUT, lead, &agent).unwrap_or_else(|e| {
        (0..graph.len())
            .map(|_| (Err(e.clone()), Traffic::default(), 0.0))
            .collect()
    })
}

/// Robot 0 on this thread, robots 1.. on threads of their own, at most `threads` of them
/// computing at a time.
fn on_threads<R: Send>(
    graph: &Graph,
    threads: usize,
    lead: impl FnOnce(&mut Endpoint) -> Result<R, NetError>,
    agent: impl Fn(usize, &mut Endpoint) -> Result<R, NetError> + Sync,
) -> Vec<Outcome<R>> {
    let m = graph.len();
    let post = Arc::new(Scheduler::new(m, threads));
    let mut links: Vec<(Place, ThreadLink)> = places(graph)
        .into_iter()
        .map(|place| {
            let link = ThreadLink {
                robot: place.robot,
                post: post.clone(),
                pending: VecDeque::new(),
            };
            (place, link)
        })
        .collect();
    // Each robot takes its first permit on its own thread, then computes until its first
    // round; its permit is given back when its agent returns or panics.
    let seated = |place: Place, link: ThreadLink| {
        let i = place.robot;
        post.enter(i);
        let seat = Seated(&post, i);
        (
            seat,
            Endpoint::new(place, Box::new(link), IN_PROCESS_TIMEOUT),
        )
    };
    let (agent, seated) = (&agent, &seated);
    std::thread::scope(|scope| {
        let rest: Vec<(Place, ThreadLink)> = links.drain(1.min(m)..).collect();
        let handles: Vec<_> = rest
            .into_iter()
            .map(|(place, link)| {
                std::thread::Builder::new()
                    .name(format!("robot-{}", place.robot))
                    .spawn_scoped(scope, move || {
                        let i = place.robot;
                        let (_seat, mut ep) = seated(place, link);
                        let r = guarded(&mut ep, |ep| agent(i, ep));
                        finished(r, &ep)
                    })
                    .expect("spawn an agent thread")
            })
            .collect();
        let mut out = Vec::with_capacity(m);
        if let Some((place, link)) = links.pop() {
            let (seat, mut ep) = seated(place, link);
            let r = guarded(&mut ep, lead);
            out.push(finished(r, &ep));
            drop(seat);
        }
        for h in handles {
            match h.join() {
                Ok(v) => out.push(v),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        out
    })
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
fn finished<R>(r: Result<R, NetError>, ep: &Endpoint) -> Outcome<R> {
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
        for exec in [Execution::Sequential, Execution::Threads(2)] {
            let run = run_in_process(&g, exec, |i, ep| {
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

    #[test]
    fn a_panicking_agent_stops_the_others_and_the_panic_comes_through() {
        let g = Graph::build(&GraphKind::Path, 5, &[]).unwrap();
        for exec in [Execution::Sequential, Execution::Threads(2)] {
            let caught = std::panic::catch_unwind(|| {
                run_in_process(&g, exec, |i, ep| {
                    ep.exchange(Kind::States, &[1.0])?;
                    if i == 2 {
                        panic!("robot 2 broke");
                    }
                    for _ in 0..5 {
                        ep.exchange(Kind::States, &[2.0])?;
                    }
                    Ok(())
                })
            });
            let Err(panic) = caught else {
                panic!("{exec:?}: the panic was not resumed");
            };
            assert_eq!(
                panic.downcast_ref::<&str>(),
                Some(&"robot 2 broke"),
                "{exec:?}"
            );
        }
    }

    #[test]
    fn fibers_that_all_wait_report_a_stall_instead_of_hanging() {
        // Robot 1 leaves without a word: its neighbours' next round can never complete.
        let g = Graph::build(&GraphKind::Path, 3, &[]).unwrap();
        let run = run_in_process(&g, Execution::Sequential, |i, ep| {
            ep.exchange(Kind::States, &[1.0])?;
            if i != 1 {
                ep.exchange(Kind::States, &[2.0])?;
            }
            Ok(())
        });
        assert!(run.results[1].is_ok());
        for i in [0, 2] {
            match &run.results[i] {
                Err(NetError::Transport(why)) => assert!(why.contains("stalled"), "{why}"),
                other => panic!("robot {i}: {other:?}"),
            }
        }
    }

    #[test]
    fn fibers_and_threads_deliver_the_same_rounds() {
        let g = Graph::build(&GraphKind::Ring, 7, &[]).unwrap();
        let team = |exec| {
            run_in_process(&g, exec, |i, ep| {
                let mut v = i as f64;
                for r in 0..20 {
                    let got = ep.exchange(Kind::States, &[v, r as f64])?;
                    v = got.iter().map(|x| x[0]).sum::<f64>() * 0.5 + v.sin();
                }
                Ok((v, ep.max(v)?))
            })
            .results
            .into_iter()
            .map(|r| r.unwrap())
            .collect::<Vec<_>>()
        };
        let one = team(Execution::Sequential);
        for exec in [Execution::Threads(1), Execution::Threads(3)] {
            let other = team(exec);
            for (a, b) in one.iter().zip(&other) {
                assert_eq!(
                    (a.0.to_bits(), a.1.to_bits()),
                    (b.0.to_bits(), b.1.to_bits())
                );
            }
        }
    }
}
