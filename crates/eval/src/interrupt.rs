//! Ctrl-C during an iterative `pgo solve` (PUDQ-RTR, LM-SE2, SE-Sync, Cartan-Sync, CPL-Sync) keeps
//! the work done: the first SIGINT only asks the solver to stop after its current outer iteration
//! ([`rtr::request_stop`]), and the estimate reached is written as usual (the staircases round,
//! certify and polish their current iterate); the second one ends the process at once (the
//! handler is installed with `SA_RESETHAND`, so the kernel restores the default action as it
//! delivers the first). On a map of 10^6 poses an iteration takes 2-9 s and the chordal
//! initialization about 15 s; an interrupt during the initialization stops the solver before its
//! first iteration, with the initial estimate.

const NOTICE: &[u8] =
    b"\npgo: interrupted: stopping after the current iteration to write its estimate \
(Ctrl-C again to quit at once)\n";

extern "C" fn on_sigint(_: libc::c_int) {
    rtr::request_stop();
    // SAFETY: write(2) is async-signal-safe; the buffer is a static.
    unsafe {
        libc::write(2, NOTICE.as_ptr().cast(), NOTICE.len());
    }
}

/// Installs the one-shot SIGINT handler (see the module's documentation), unless SIGINT is
/// ignored, as it is for a shell script's background jobs: they stay deaf to it.
pub(crate) fn install() {
    #[cfg(unix)]
    // SAFETY: sigaction reads the current disposition into and installs plain data; the handler
    // only stores an atomic and calls write(2).
    unsafe {
        let mut current: libc::sigaction = std::mem::zeroed();
        if libc::sigaction(libc::SIGINT, std::ptr::null(), &mut current) != 0
            || current.sa_sigaction == libc::SIG_IGN
        {
            return;
        }
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_sigint as extern "C" fn(libc::c_int) as libc::sighandler_t;
        action.sa_flags = libc::SA_RESETHAND | libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGINT, &action, std::ptr::null_mut());
    }
}
