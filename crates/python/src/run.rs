//! Long work off the interpreter: the GIL released, Ctrl-C seen.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// Sets its flag when dropped: the worker's end, a panic included.
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// Runs `work` on a worker thread with the GIL released, looking for Python signals every
/// 50 ms. On Ctrl-C (`KeyboardInterrupt`, or any error a signal handler raises) `stop` is
/// set, so the registration ends at its next iteration and skips its optional stages;
/// the worker is waited for and the signal's exception raised. A panic in the worker is a
/// `RuntimeError`, never a crash of the interpreter.
pub fn run_interruptible<T: Send>(
    py: Python<'_>,
    stop: &Arc<AtomicBool>,
    work: impl FnOnce() -> T + Send,
) -> PyResult<T> {
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        let worker = s.spawn(|| {
            let _end = SetOnDrop(&done);
            work()
        });
        let mut interrupted = None;
        while !done.load(Ordering::SeqCst) {
            py.detach(|| {
                let t = Instant::now();
                while !done.load(Ordering::SeqCst) && t.elapsed() < Duration::from_millis(50) {
                    std::thread::sleep(Duration::from_millis(2));
                }
            });
            if interrupted.is_none()
                && let Err(e) = py.check_signals()
            {
                stop.store(true, Ordering::SeqCst);
                interrupted = Some(e);
            }
        }
        let out = py.detach(|| worker.join());
        if let Some(e) = interrupted {
            return Err(e);
        }
        out.map_err(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            PyRuntimeError::new_err(format!(
                "stablescore: internal error (a panic: {what}); please report it"
            ))
        })
    })
}
