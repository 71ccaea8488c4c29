//! [`kincal_solver::cancel`]: a request stops LM and the trust region before their next
//! iteration with `Status::Cancelled`; cleared, the same solve runs to convergence. Its own
//! test binary (its own process): the flag is process-wide, and would stop the solves of the
//! crate's unit tests running beside it.

use kincal_solver::test_problems::Rosenbrock as Rosen;
use kincal_solver::{Status, cancel, lm, trust_region};

#[test]
fn a_request_stops_both_solvers_between_iterations() {
    let s = lm::Settings {
        delta: 0.0,
        ..lm::Settings::default()
    };
    let x0 = [-1.2, 1.0];
    let (lo, hi) = ([-5.0, -5.0], [5.0, 5.0]);
    let ts = trust_region::Settings::from(&s);
    // requested from the observer of iteration 3 (as a signal handler would, mid-solve)
    let stop_at_3 = |it: &kincal_solver::Iteration| {
        if it.iteration == 3 {
            cancel::request();
        }
    };
    let a = lm::solve(&Rosen, &x0, &s, stop_at_3);
    assert!(cancel::requested());
    assert_eq!((a.status, a.iterations), (Status::Cancelled, 3));
    assert!(!a.status.is_converged());
    assert_eq!(a.status.as_str(), "cancelled");
    // still requested: the next solve stops before its first iteration
    let b = trust_region::solve(&Rosen, &x0, &lo, &hi, &ts, |_| {});
    assert_eq!((b.status, b.iterations), (Status::Cancelled, 0));
    assert_eq!(b.x, x0.to_vec());
    cancel::clear();
    let c = lm::solve(&Rosen, &x0, &s, |_| {});
    assert!(c.status.is_converged(), "{:?}", c.status);
    assert!(c.iterations > 3);
    assert!((c.x[0] - 1.0).abs() < 1e-8 && (c.x[1] - 1.0).abs() < 1e-8);
    cancel::clear();
    let t = trust_region::solve(&Rosen, &x0, &lo, &hi, &ts, stop_at_3);
    assert_eq!((t.status, t.iterations), (Status::Cancelled, 3));
    cancel::clear();
}
