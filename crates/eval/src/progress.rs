//! A one-line progress display for single long runs (`pgo solve`, `pgo init`): on a map of 10^6
//! poses a solve takes one to four minutes, its chordal initialization alone 13 s. The line shows
//! the phase, the elapsed time and, for iterative solvers, the last outer iteration. It is drawn on
//! stderr only when stderr is a terminal, so scripts, sweeps and tests that capture the output see
//! nothing of it, and the one-line JSON summary on stdout is untouched.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;

/// The progress line of one command; cleared when dropped.
pub(crate) struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A line on stderr when `wanted` and stderr is a terminal; otherwise a hidden one.
    pub(crate) fn on_terminal(wanted: bool) -> Self {
        if !(wanted && std::io::stderr().is_terminal()) {
            return Self::hidden();
        }
        let bar = ProgressBar::new_spinner();
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        // Redraws the elapsed time during phases that report nothing (a factorization, SE-Sync's
        // staircase); the ticker thread wakes four times a second.
        bar.enable_steady_tick(Duration::from_millis(250));
        Progress { bar }
    }

    /// A line that is never drawn (its messages are still kept).
    pub(crate) fn hidden() -> Self {
        Progress {
            bar: ProgressBar::hidden(),
        }
    }

    /// Shows what the command is doing now.
    pub(crate) fn phase(&self, what: impl Into<String>) {
        self.bar.set_message(what.into());
    }

    /// An observer of `solver`'s outer iterations that shows the last one and never stops it.
    pub(crate) fn iterations<'a>(
        &'a self,
        solver: &'a str,
    ) -> impl FnMut(&rtr::IterInfo) -> bool + 'a {
        move |i| {
            self.phase(format!(
                "{solver}: iteration {}, cost {:.6e}, |grad| {:.3e}",
                i.k, i.cost, i.grad_norm
            ));
            true
        }
    }

    /// Clears the line for good (before the command prints its results).
    pub(crate) fn done(&self) {
        self.bar.finish_and_clear();
    }

    /// The message shown now.
    #[cfg(test)]
    fn message(&self) -> String {
        self.bar.message()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.done();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_follows_phases_and_iterations_without_stopping_the_solver() {
        let p = Progress::hidden();
        p.phase("reading map.g2o");
        assert_eq!(p.message(), "reading map.g2o");
        let info = rtr::IterInfo {
            k: 3,
            time_s: 1.0,
            cost: 1514981.03,
            grad_norm: 0.0018,
            radius: 733.6,
            rho: 0.99,
            accepted: true,
            inner_iterations: 5,
            tcg_stop: None,
        };
        let mut observe = p.iterations("pudq-rtr");
        assert!(observe(&info), "the observer must never stop the solver");
        assert_eq!(
            p.message(),
            "pudq-rtr: iteration 3, cost 1.514981e6, |grad| 1.800e-3"
        );
    }

    #[test]
    fn nothing_is_drawn_unless_asked() {
        // Not wanted: hidden whatever stderr is (under `cargo test` it may be a terminal).
        assert!(Progress::on_terminal(false).bar.is_hidden());
    }
}
