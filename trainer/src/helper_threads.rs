//! Helper threads started once and kept for the whole process: the actor, the target unroll,
//! APS's aux head and the update's row pieces run on them instead of on threads spawned for
//! each update (≈ 7 per update before session 25: each a `clone3`, a stack mapped and unmapped
//! and a new allocator heap; a 10 s 5m_vs_6m loop made 2 371 of them, it now makes 4).
//!
//! Each helper is a one-thread rayon pool. A job's own rayon calls (burn-flex's reductions,
//! gemm's large products) therefore see one thread, as they do on the global pool of one thread
//! the binary sets (`main.rs`), so they split their work, and add their sums, the same way: a job
//! gives the same bits on a helper as on the binary's other threads (the Python extension pins the
//! global pool the same way when it is imported, [`pin_global_pool`]). A helper runs one job at a time; a job that waits
//! (APS's aux head for its pieces) waits on other helpers, never on its own, so none deadlocks.
//! A helper that splits its own work gets piece helpers of its own (APS's aux head beside the
//! Q head), so the threads run as many at once as the spawned ones did.

use std::panic::{self, AssertUnwindSafe};
use std::sync::{mpsc, Mutex};

/// Which helper a job runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Helper {
    /// The actor, beside the learner (`training`'s overlap). Each thread that asks for it gets
    /// an actor of its own, stopped when that thread ends, so runs trained side by side in one
    /// process (`sweep --jobs N` on threads, Python threads) still act at the same time; their
    /// updates take turns anyway (`training::UPDATE_LOCK`), so they share the other helpers.
    Actor,
    /// The target network's unroll, beside the online one.
    Target,
    /// APS's teacher and aux losses, beside the rest of the update.
    Aux,
    /// Row piece `k ≥ 1` of split work that a thread of role `owner` gave out ([`on_pieces`];
    /// piece 0 runs on that thread itself). Each role has its own piece helpers, so the aux
    /// head's pieces never queue behind the Q head's (they share the cores as the OS schedules
    /// them, as spawned threads did).
    Piece {
        /// The role of the thread that split the work.
        owner: Role,
        /// The piece's index.
        k: usize,
    },
}

/// What a thread is for, as far as the pieces it gives out go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// Any thread that is not a helper (the learner's).
    Learner,
    /// The [`Helper::Actor`] thread.
    Actor,
    /// The [`Helper::Target`] thread.
    Target,
    /// The [`Helper::Aux`] thread.
    Aux,
}

thread_local! {
    /// This thread's role, set when a helper's thread starts (a piece helper takes its owner's;
    /// no piece splits its work again today, and if one did, a rayon worker that waits runs the
    /// jobs queued on its own pool, so that could not deadlock either).
    static THIS_ROLE: std::cell::Cell<Role> = const { std::cell::Cell::new(Role::Learner) };
}

impl Helper {
    fn role(self) -> Role {
        match self {
            Helper::Actor => Role::Actor,
            Helper::Target => Role::Target,
            Helper::Aux => Role::Aux,
            Helper::Piece { owner, .. } => owner,
        }
    }

    fn thread_name(self) -> String {
        match self {
            Helper::Actor | Helper::Target | Helper::Aux => self.role().name().into(),
            Helper::Piece { owner, k } => format!("{}-piece-{k}", owner.name()),
        }
    }
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Learner => "aps",
            Role::Actor => "aps-actor",
            Role::Target => "aps-target",
            Role::Aux => "aps-aux",
        }
    }
}

/// Pins rayon's global pool, which burn-flex's reductions and gemm's large products use, to one
/// thread unless `RAYON_NUM_THREADS` says otherwise. flex gains nothing from a second thread at
/// the learner's shapes (`trainer bench`: 80 ms per QMIX update with one, 135 ms with two) and
/// the actor and the helpers already use the second core (APS on 3m, 60k steps: 23 s vs 41 s).
/// `trainer` calls it first thing and the Python extension when it is imported; a pool that
/// already exists stays as it is.
pub fn pin_global_pool() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Only fails when a pool already exists, which then stays as it is.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build_global();
    }
}

/// The shared helpers started so far; each pool lives as long as the process (a handful).
static POOLS: Mutex<Vec<(Helper, &'static rayon::ThreadPool)>> = Mutex::new(Vec::new());

thread_local! {
    /// This thread's actor, started on first use and stopped when the thread ends (a Python
    /// or sweep thread that trained leaves no thread behind).
    static ACTOR: std::cell::OnceCell<rayon::ThreadPool> = const { std::cell::OnceCell::new() };
}

/// A one-thread pool for `helper`.
fn start(helper: Helper) -> rayon::ThreadPool {
    let name = helper.thread_name();
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .thread_name(move |_| name.clone())
        .start_handler(move |_| THIS_ROLE.with(|r| r.set(helper.role())))
        .build()
        .unwrap_or_else(|e| panic!("cannot start the {helper:?} helper thread: {e}"))
}

/// `f` on `helper`'s pool (the calling thread's own, for the actor), started on first use.
fn with_pool<R>(helper: Helper, f: impl FnOnce(&rayon::ThreadPool) -> R) -> R {
    if helper == Helper::Actor {
        return ACTOR.with(|actor| f(actor.get_or_init(|| start(helper))));
    }
    let pool = {
        let mut pools = POOLS
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        match pools.iter().find(|(h, _)| *h == helper) {
            Some((_, pool)) => *pool,
            None => {
                let pool: &'static rayon::ThreadPool = Box::leak(Box::new(start(helper)));
                pools.push((helper, pool));
                pool
            }
        }
    };
    f(pool)
}

/// Runs `on_helper` on `helper` and `here` on this thread at the same time; both have finished
/// when it returns. A panic in `on_helper` comes back as its `Err` (as `JoinHandle::join`'s).
pub fn join<A: Send, B>(
    helper: Helper,
    on_helper: impl FnOnce() -> A + Send,
    here: impl FnOnce() -> B,
) -> (std::thread::Result<A>, B) {
    let mut helped = None;
    let slot = &mut helped;
    let b = with_pool(helper, |pool| {
        pool.in_place_scope(|scope| {
            scope.spawn(move |_| *slot = Some(panic::catch_unwind(AssertUnwindSafe(on_helper))));
            here()
        })
    });
    (helped.expect("the scope ran its job"), b)
}

/// A job handed to a helper with [`spawn`]; [`Pending::join`] waits for its result.
#[derive(Debug)]
pub struct Pending<T>(mpsc::Receiver<std::thread::Result<T>>);

impl<T> Pending<T> {
    /// The job's result once it has finished; a panic in it comes back as `Err`.
    pub fn join(self) -> std::thread::Result<T> {
        self.0
            .recv()
            .expect("a helper finishes every job it is given")
    }
}

/// Starts `job` on `helper` and returns at once (a kept thread's `std::thread::spawn`).
pub fn spawn<T: Send + 'static>(
    helper: Helper,
    job: impl FnOnce() -> T + Send + 'static,
) -> Pending<T> {
    let (tx, rx) = mpsc::sync_channel(1);
    with_pool(helper, |pool| {
        pool.spawn(move || {
            // The receiver may be gone (its update panicked); the result is then not wanted.
            let _ = tx.send(panic::catch_unwind(AssertUnwindSafe(job)));
        })
    });
    Pending(rx)
}

/// `run` on every job, the first on this thread and job `k` on this thread's [`Helper::Piece`]
/// `k`, all at once; the results in job order. A panic in any job is raised here once all have
/// finished.
pub fn on_pieces<J: Send, T: Send>(jobs: Vec<J>, run: impl Fn(J) -> T + Sync) -> Vec<T> {
    let mut slots: Vec<(Option<J>, Option<T>)> =
        jobs.into_iter().map(|j| (Some(j), None)).collect();
    if let Some((first, rest)) = slots.split_first_mut() {
        let owner = THIS_ROLE.with(std::cell::Cell::get);
        spread(owner, 1, rest.iter_mut(), &run, first);
    }
    slots
        .into_iter()
        .map(|(_, out)| out.expect("every piece ran"))
        .collect()
}

/// One nested scope per helper: the next slot's job on `owner`'s piece `k`, then the rest, then
/// (in the innermost scope) `first` on this thread; each scope waits for its job before it
/// closes.
fn spread<J: Send, T: Send, F: Fn(J) -> T + Sync>(
    owner: Role,
    k: usize,
    mut rest: std::slice::IterMut<'_, (Option<J>, Option<T>)>,
    run: &F,
    first: &mut (Option<J>, Option<T>),
) {
    let run_slot = |slot: &mut (Option<J>, Option<T>)| {
        let job = slot.0.take().expect("each piece runs once");
        slot.1 = Some(run(job));
    };
    match rest.next() {
        None => run_slot(first),
        Some(slot) => with_pool(Helper::Piece { owner, k }, |pool| {
            pool.in_place_scope(|scope| {
                scope.spawn(move |_| run_slot(slot));
                spread(owner, k + 1, rest, run, first);
            })
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thread_name() -> String {
        std::thread::current().name().unwrap_or("").to_owned()
    }

    #[test]
    fn pieces_run_on_their_helpers_and_come_back_in_order() {
        let out = on_pieces(vec![10, 20, 30], |j| (j + 1, thread_name()));
        assert_eq!(out[0].0, 11);
        assert_eq!(out[1], (21, "aps-piece-1".to_owned()));
        assert_eq!(out[2], (31, "aps-piece-2".to_owned()));
        assert_ne!(out[0].1, "aps-piece-1");
        assert!(on_pieces(Vec::<u8>::new(), |j| j).is_empty());
    }

    #[test]
    fn pieces_may_borrow_and_run_at_once() {
        // Piece 1 waits for piece 0 (on this thread) to count: only possible if both run at once.
        let counter = std::sync::atomic::AtomicUsize::new(0);
        let data = [1.0f32, 2.0, 3.0, 4.0];
        let sums = on_pieces(vec![0..2, 2..4], |r| {
            use std::sync::atomic::Ordering::SeqCst;
            if r.start == 0 {
                counter.fetch_add(1, SeqCst);
            } else {
                while counter.load(SeqCst) == 0 {
                    std::hint::spin_loop();
                }
            }
            data[r].iter().sum::<f32>()
        });
        assert_eq!(sums, vec![3.0, 7.0]);
    }

    #[test]
    fn join_runs_both_and_returns_a_helper_panic_as_err() {
        let (a, b) = join(Helper::Target, thread_name, || 2);
        assert_eq!((a.unwrap(), b), ("aps-target".to_owned(), 2));
        let (a, b) = join(Helper::Actor, || -> u8 { panic!("actor down") }, || 3);
        assert!(a.is_err());
        assert_eq!(b, 3);
        // The helper survives its job's panic.
        let (a, _) = join(Helper::Actor, || 5, || ());
        assert_eq!(a.unwrap(), 5);
    }

    #[test]
    fn threads_get_actors_of_their_own_that_act_at_once() {
        // Two threads' actor jobs each wait for the other's to start: both must run at once.
        let started = std::sync::Barrier::new(2);
        std::thread::scope(|scope| {
            let act = || {
                join(
                    Helper::Actor,
                    || {
                        started.wait();
                        std::thread::current().id()
                    },
                    || (),
                )
                .0
                .unwrap()
            };
            let a = scope.spawn(act);
            let b = scope.spawn(act);
            assert_ne!(a.join().unwrap(), b.join().unwrap());
        });
    }

    #[test]
    fn spawned_jobs_finish_later_and_keep_their_panics() {
        let pending = spawn(Helper::Aux, || (0..100u64).sum::<u64>());
        assert_eq!(pending.join().unwrap(), 4950);
        assert!(spawn(Helper::Aux, || -> u8 { panic!("aux down") })
            .join()
            .is_err());
    }

    #[test]
    fn nested_rayon_calls_on_a_helper_see_one_thread() {
        let (n, _) = join(Helper::Target, rayon::current_num_threads, || ());
        assert_eq!(n.unwrap(), 1);
        let n = on_pieces(vec![(), ()], |()| rayon::current_num_threads());
        assert_eq!(n[1], 1);
    }

    #[test]
    fn a_helper_splits_work_onto_pieces_of_its_own() {
        let pending = spawn(Helper::Aux, || on_pieces(vec![0, 1], |_| thread_name()));
        let names = pending.join().unwrap();
        assert_eq!(
            names,
            vec!["aps-aux".to_owned(), "aps-aux-piece-1".to_owned()]
        );
    }
}
