//! The two-way fork-join behind `threads = 2`: [`Join`] runs two independent jobs, one
//! after the other ([`Seq`]) or side by side ([`Pair`] with a [`Worker`], one long-lived
//! thread per agent). The callers (the TD3 update, the networks, the subspace basis) hand
//! it jobs on disjoint data that each compute exactly what they would alone, so a result has
//! the same bits on one thread or two.

/// Runs two independent jobs and returns when both are done: one after the other
/// ([`Seq`]) or side by side on two threads (TD3's worker). The jobs touch disjoint data.
pub trait Join {
    fn join(&self, a: impl FnOnce() + Send, b: impl FnOnce() + Send);
    /// Whether the jobs really run side by side: work that only pays when split (and costs
    /// a little when split on one thread) asks before it splits.
    fn parallel(&self) -> bool;
}

/// [`Join`] on the calling thread: `a` then `b`.
pub struct Seq;

impl Join for Seq {
    fn join(&self, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
        a();
        b();
    }
    fn parallel(&self) -> bool {
        false
    }
}

/// Run `a` and `b`: one after the other without a worker (`threads = 1`), side by side with
/// one (`b` on the worker). They touch disjoint data (one critic each, two halves of the
/// rows) and each does exactly what it does alone, so the results are the same bits either way.
pub(crate) fn both(worker: Option<&Worker>, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    match worker {
        None => {
            a();
            b();
        }
        Some(w) => w.run(a, b),
    }
}

/// An agent's [`Join`] (the update's network code, the round's subspace basis): [`both`]
/// with its worker, if any.
pub(crate) struct Pair<'w>(pub(crate) Option<&'w Worker>);

impl Join for Pair<'_> {
    fn join(&self, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
        both(self.0, a, b)
    }
    fn parallel(&self) -> bool {
        self.0.is_some()
    }
}

/// A [`Join`] for tests that runs `b` before `a` on the calling thread and says it is
/// parallel, so that a split whose halves were not independent shows up as different bits.
#[cfg(test)]
pub(crate) struct Reversed;

#[cfg(test)]
impl Join for Reversed {
    fn join(&self, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
        b();
        a();
    }
    fn parallel(&self) -> bool {
        true
    }
}

type Job = Box<dyn FnOnce() + Send + 'static>;

/// One long-lived thread that runs a job while the caller runs another (a two-way
/// `join`). Started once: a scoped thread per product cost ~0.6 ms of system time per TD3
/// step on the 2-core VMs (stack mapping, page faults), most of what the second critic saves.
pub(crate) struct Worker {
    jobs: Option<std::sync::mpsc::Sender<Job>>,
    done: std::sync::Mutex<std::sync::mpsc::Receiver<std::thread::Result<()>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Worker {
    pub(crate) fn start() -> Option<Worker> {
        let (jobs, rx) = std::sync::mpsc::channel::<Job>();
        let (tx, done) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("tfms3-td3".into())
            .spawn(move || {
                for job in rx {
                    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job));
                    if tx.send(r).is_err() {
                        break;
                    }
                }
            })
            .ok()?;
        Some(Worker { jobs: Some(jobs), done: std::sync::Mutex::new(done), thread: Some(thread) })
    }

    /// `a` here and `b` on the worker; returns when both are done (a panic in either is
    /// re-raised here, after both have finished).
    pub(crate) fn run<'a>(&self, a: impl FnOnce() + Send, b: impl FnOnce() + Send + 'a) {
        let done = self.done.lock().unwrap_or_else(|p| p.into_inner());
        let job: Box<dyn FnOnce() + Send + 'a> = Box::new(b);
        // SAFETY: the job borrows data of lifetime 'a; it is run and dropped on the worker
        // before `done.recv()` below returns, and this function does not return (or unwind)
        // before that, so the borrows outlive the job. The lock keeps the jobs of two
        // callers apart.
        let job: Job = unsafe { std::mem::transmute::<Box<dyn FnOnce() + Send + 'a>, Job>(job) };
        let sent = self.jobs.as_ref().map(|j| j.send(job));
        match sent {
            Some(Ok(())) => {
                let ra = std::panic::catch_unwind(std::panic::AssertUnwindSafe(a));
                let rb = done.recv();
                if let Err(p) = ra {
                    std::panic::resume_unwind(p);
                }
                match rb {
                    Ok(Err(p)) => std::panic::resume_unwind(p),
                    Ok(Ok(())) => {}
                    Err(_) => panic!("the TD3 worker thread ended"),
                }
            }
            // The worker is gone (it never ends while its Td3 lives): the job came back
            // unrun inside the error; refuse rather than lose its work.
            _ => panic!("the TD3 worker thread is not running"),
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.jobs = None; // ends the worker's loop
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Where a `Td3` keeps its worker: started on first use with `threads = 2`, not cloned (a
/// clone starts its own, so two clones never share one).
#[derive(Default)]
pub(crate) struct WorkerSlot(Option<Worker>);

impl WorkerSlot {
    /// Start the worker if `threads` asks for one and none runs yet.
    pub(crate) fn start(&mut self, threads: u32) {
        if threads >= 2 && self.0.is_none() {
            self.0 = Worker::start();
        }
    }

    pub(crate) fn get(&self, threads: u32) -> Option<&Worker> {
        if threads >= 2 {
            self.0.as_ref()
        } else {
            None
        }
    }
}

impl Clone for WorkerSlot {
    fn clone(&self) -> Self {
        WorkerSlot(None)
    }
}

impl std::fmt::Debug for WorkerSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() { "WorkerSlot(started)" } else { "WorkerSlot(none)" })
    }
}
