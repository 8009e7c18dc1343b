//! A two-way fork-join with a spinning partner thread: how the CPU backend puts its second core
//! to work on one large product.
//!
//! `Partner::join(a, b)` runs `a` on the calling thread and offers `b` to the partner; if the
//! partner has not picked `b` up by the time `a` is done, the caller takes it back and runs it
//! itself. Which thread ran `b` never changes a result: the two halves write disjoint outputs.
//!
//! Why not rayon: on small VMs a sleeping worker takes tens of microseconds to wake, comparable
//! to one 256×256×256 product, so a rayon split per product measured *slower* than none
//! (benches/NOTES.md). The partner instead spins for [`SPIN`] after its last job (a gradient
//! step's products come back to back) and parks after that, so it costs nothing between steps.

use std::any::Any;
use std::cell::UnsafeCell;
use std::panic::{self, AssertUnwindSafe};
use std::ptr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicPtr, Ordering::SeqCst};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use super::float_mode;

/// How long the partner spins for new work after its last job before it parks.
const SPIN: Duration = Duration::from_micros(500);

/// A type-erased job offered to the partner: `run(data)` executes it exactly once.
struct JobRef {
    data: *const (),
    run: unsafe fn(*const ()),
    /// The caller's float mode ([`float_mode`]), which the partner adopts to run it.
    mode: u32,
}

/// The job `b` of one `join`, living on the caller's stack until the join returns.
struct StackJob<F> {
    f: UnsafeCell<Option<F>>,
    panic: UnsafeCell<Option<Box<dyn Any + Send>>>,
    done: AtomicBool,
}

impl<F: FnOnce()> StackJob<F> {
    /// SAFETY: `data` points to a live `StackJob<F>` whose `f` no other thread touches now.
    unsafe fn run(data: *const ()) {
        let job = unsafe { &*(data as *const Self) };
        let f = unsafe { (*job.f.get()).take() }.expect("partner job run twice");
        if let Err(p) = panic::catch_unwind(AssertUnwindSafe(f)) {
            unsafe { *job.panic.get() = Some(p) };
        }
        job.done.store(true, SeqCst);
    }
}

struct Shared {
    /// The offered job (null: none). Whoever swaps it out owns running it.
    slot: AtomicPtr<JobRef>,
    sleeping: AtomicBool,
    shutdown: AtomicBool,
}

/// The partner thread (see the module docs). Dropping it stops the thread.
#[derive(Debug)]
pub struct Partner {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Shared")
    }
}

impl Partner {
    /// Starts the partner thread (`None` if the OS refuses a thread).
    pub fn spawn() -> Option<Self> {
        let shared = Arc::new(Shared {
            slot: AtomicPtr::new(ptr::null_mut()),
            sleeping: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
        });
        let s = shared.clone();
        let thread = thread::Builder::new().name("asac-cpu-partner".into()).spawn(move || partner_loop(&s)).ok()?;
        Some(Self { shared, thread: Some(thread) })
    }

    /// Runs `a` here and `b` on the partner (or here, after `a`, if the partner is late);
    /// returns when both are done. A panic in either is resumed on the caller after both ended.
    pub fn join<A: FnOnce() + Send, B: FnOnce() + Send>(&self, a: A, b: B) {
        let job = StackJob { f: UnsafeCell::new(Some(b)), panic: UnsafeCell::new(None), done: AtomicBool::new(false) };
        let data = &job as *const StackJob<B> as *const ();
        let mut jref = JobRef { data, run: StackJob::<B>::run, mode: float_mode::get() };
        let jptr: *mut JobRef = &mut jref;
        self.shared.slot.store(jptr, SeqCst);
        if self.shared.sleeping.load(SeqCst)
            && let Some(t) = &self.thread
        {
            t.thread().unpark();
        }
        let ra = panic::catch_unwind(AssertUnwindSafe(a));
        if self.shared.slot.compare_exchange(jptr, ptr::null_mut(), SeqCst, SeqCst).is_ok() {
            // Not taken: run it here. SAFETY: we own the job again; no other thread holds it.
            unsafe { StackJob::<B>::run(jref.data) };
        } else {
            while !job.done.load(SeqCst) {
                std::hint::spin_loop();
            }
        }
        // Both halves are done: `job` and `jref` are no longer referenced by the partner.
        if let Err(p) = ra {
            panic::resume_unwind(p);
        }
        if let Some(p) = job.panic.into_inner() {
            panic::resume_unwind(p);
        }
    }
}

fn partner_loop(s: &Shared) {
    let mut last = Instant::now();
    loop {
        let p = s.slot.swap(ptr::null_mut(), SeqCst);
        if !p.is_null() {
            // SAFETY: we swapped the pointer out, so we own running the job; the caller keeps
            // `JobRef` and the job alive until it sees `done`.
            unsafe {
                let JobRef { data, run, mode } = p.read();
                if float_mode::get() != mode {
                    float_mode::set(mode);
                }
                run(data);
            }
            last = Instant::now();
            continue;
        }
        if s.shutdown.load(SeqCst) {
            return;
        }
        if last.elapsed() < SPIN {
            std::hint::spin_loop();
            continue;
        }
        s.sleeping.store(true, SeqCst);
        if s.slot.load(SeqCst).is_null() && !s.shutdown.load(SeqCst) {
            thread::park();
        }
        s.sleeping.store(false, SeqCst);
        last = Instant::now();
    }
}

impl Drop for Partner {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, SeqCst);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_halves_run_exactly_once() {
        let p = Partner::spawn().unwrap();
        for i in 0..2000 {
            let (mut x, mut y) = (0u64, 0u64);
            p.join(|| x += i, || y += 2 * i);
            assert_eq!((x, y), (i, 2 * i));
            if i % 500 == 0 {
                thread::sleep(SPIN * 2); // the partner parks; the next join must wake or bypass it
            }
        }
    }

    #[test]
    fn a_panic_in_either_half_reaches_the_caller_after_both_ended() {
        let p = Partner::spawn().unwrap();
        let done = AtomicBool::new(false);
        let r = panic::catch_unwind(AssertUnwindSafe(|| {
            p.join(|| panic!("a failed"), || done.store(true, SeqCst));
        }));
        assert!(r.is_err() && done.load(SeqCst));
        let r = panic::catch_unwind(AssertUnwindSafe(|| p.join(|| {}, || panic!("b failed"))));
        assert!(r.is_err());
        let mut x = 0;
        p.join(|| x += 1, || {});
        assert_eq!(x, 1, "the partner survives a panicking job");
    }
}
