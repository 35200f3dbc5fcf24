//! The sequential in-process driver: every robot's agent in a fiber (a coroutine with its
//! own stack) on the calling thread. A robot that waits for a round's messages suspends
//! its fiber; the sender that completes them queues it, and the driver resumes the queued
//! fibers one after another. A hand-over is a switch of stacks in user space, where a
//! thread per robot paid a thread switch (≈ 20–40 µs on a 2-core VM, measured: a third of
//! a 1024-robot learning iteration; docs/performance.md, twelfth pass).

use super::endpoint::{batch_complete, Endpoint, Link, NetError, Place};
use super::message::Message;
use super::Traffic;
use corosensei::stack::DefaultStack;
use corosensei::{Coroutine, CoroutineResult, Yielder};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::time::{Duration, Instant};

/// A robot's fiber stack: as large as a spawned thread's (2 MiB, reserved, touched on use).
const FIBER_STACK: usize = 2 << 20;
/// Robot 0's (the lead, which used to run on the calling thread): as large as a main
/// thread's.
const LEAD_STACK: usize = 8 << 20;

/// What a robot's fiber returns: its result, traffic and compute seconds.
pub(super) type Outcome<R> = (Result<R, NetError>, Traffic, f64);

/// The team's inboxes and the queue of robots that can go on.
struct Post {
    inbox: Vec<Vec<Message>>,
    /// Messages robot i is suspended until (0: it is not waiting).
    want: Vec<usize>,
    ready: VecDeque<usize>,
    /// Every unfinished robot waits and none can be woken: a waiting robot is resumed
    /// to report it instead of waiting forever.
    stalled: bool,
}

impl Post {
    fn has(&self, i: usize, want: usize) -> bool {
        batch_complete(&self.inbox[i], want)
    }
}

/// Robot `robot`'s link: posts into the team's inboxes; waiting suspends its fiber.
struct FiberLink {
    robot: usize,
    post: Rc<RefCell<Post>>,
    /// The yielder of the fiber this link lives in.
    yielder: *const Yielder<(), ()>,
}

// SAFETY: a `FiberLink` is created inside its fiber, used only there, and dropped before
// the fiber returns; fibers are never moved off the thread that runs them (`Coroutine` is
// not `Send`). `Link: Send` is for the threaded drivers.
unsafe impl Send for FiberLink {}

impl FiberLink {
    /// Suspends until robot i has `want` messages (or an abort); the driver resumes it.
    fn wait(&mut self, want: usize) -> Result<Vec<Message>, NetError> {
        let want = want.max(1);
        loop {
            {
                let mut p = self.post.borrow_mut();
                if p.has(self.robot, want) {
                    p.want[self.robot] = 0;
                    return Ok(std::mem::take(&mut p.inbox[self.robot]));
                }
                if p.stalled {
                    p.want[self.robot] = 0;
                    return Err(if crate::interrupt::requested() {
                        NetError::Interrupted
                    } else {
                        NetError::Transport(format!(
                            "in-process team stalled: robot {} and every other unfinished \
                             robot wait for messages",
                            self.robot
                        ))
                    });
                }
                p.want[self.robot] = want;
            }
            // SAFETY: the yielder outlives this link (see `unsafe impl Send` above).
            unsafe { (*self.yielder).suspend(()) };
        }
    }
}

impl Link for FiberLink {
    fn send(&mut self, msg: Message) -> Result<(), NetError> {
        let mut p = self.post.borrow_mut();
        let j = msg.to;
        if j >= p.inbox.len() {
            return Err(NetError::Transport(format!("no robot {j}")));
        }
        p.inbox[j].push(msg);
        if p.want[j] > 0 && p.has(j, p.want[j]) {
            p.want[j] = 0;
            p.ready.push_back(j);
        }
        Ok(())
    }

    fn recv(&mut self, _deadline: Instant) -> Result<Option<Message>, NetError> {
        let mut got = self.wait(1)?;
        let first = got.remove(0);
        // The rest go back in front of anything newer, in the order they came.
        let mut p = self.post.borrow_mut();
        got.append(&mut p.inbox[self.robot]);
        p.inbox[self.robot] = got;
        Ok(Some(first))
    }

    fn recv_batch(&mut self, want: usize, _deadline: Instant) -> Result<Vec<Message>, NetError> {
        self.wait(want)
    }
}

type Fiber<R> = Coroutine<(), (), Outcome<R>, DefaultStack>;

/// Runs `lead` as robot 0 and `agent(i, ·)` as robots 1.. of a team at `places`, one fiber
/// each on this thread (the caller wraps the agents: panic guard, outcome). Returns every
/// robot's outcome; a panic in a fiber is resumed here after the others have stopped
/// (they are told by the panicking robot's abort messages).
pub(super) fn run<R>(
    places: Vec<Place>,
    timeout: Duration,
    lead: impl FnOnce(&mut Endpoint) -> Outcome<R>,
    agent: &impl Fn(usize, &mut Endpoint) -> Outcome<R>,
) -> Result<Vec<Outcome<R>>, NetError> {
    let m = places.len();
    let post = Rc::new(RefCell::new(Post {
        inbox: vec![Vec::new(); m],
        want: vec![0; m],
        ready: (0..m).collect(),
        stalled: false,
    }));
    let mut lead = Some(lead);
    let mut fibers: Vec<Option<Fiber<R>>> = Vec::with_capacity(m);
    for place in places {
        let size = if place.robot == 0 {
            LEAD_STACK
        } else {
            FIBER_STACK
        };
        let stack = DefaultStack::new(size)
            .map_err(|e| NetError::Transport(format!("cannot allocate a fiber's stack: {e}")))?;
        let post = post.clone();
        let lead = if place.robot == 0 { lead.take() } else { None };
        let body = move |y: &Yielder<(), ()>, ()| {
            let i = place.robot;
            let link = FiberLink {
                robot: i,
                post,
                yielder: y as *const _,
            };
            let mut ep = Endpoint::new(place, Box::new(link), timeout);
            match lead {
                Some(lead) => lead(&mut ep),
                None => agent(i, &mut ep),
            }
        };
        // SAFETY: every fiber borrows only `agent` and what `lead` holds, which outlive
        // this function; the fibers are run to completion or dropped (unwound) before it
        // returns, and never leaked.
        fibers.push(Some(unsafe {
            Coroutine::with_stack_unchecked(stack, body)
        }));
    }
    let mut outcomes: Vec<Option<Outcome<R>>> = (0..m).map(|_| None).collect();
    let mut panic = None;
    loop {
        let next = post.borrow_mut().ready.pop_front();
        let Some(i) = next else {
            let waiting: Vec<usize> = (0..m).filter(|&i| outcomes[i].is_none()).collect();
            if waiting.is_empty() {
                break;
            }
            let mut p = post.borrow_mut();
            p.stalled = true;
            p.ready.extend(waiting);
            continue;
        };
        let Some(fiber) = fibers[i].as_mut() else {
            continue;
        };
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| fiber.resume(()))) {
            Ok(CoroutineResult::Yield(())) => {}
            Ok(CoroutineResult::Return(out)) => {
                outcomes[i] = Some(out);
                fibers[i] = None;
            }
            Err(p) => {
                fibers[i] = None;
                outcomes[i] = Some((
                    Err(NetError::Transport("panicked".into())),
                    Traffic::default(),
                    0.0,
                ));
                panic.get_or_insert(p);
            }
        }
    }
    if let Some(p) = panic {
        std::panic::resume_unwind(p);
    }
    Ok(outcomes
        .into_iter()
        .map(|o| o.expect("every fiber finished"))
        .collect())
}
