//! Smaller hardening items of the service: a planner panic is answered with a 503
//! `solver-failed` problem (never a 500) and the service keeps solving; the bearer
//! token check rejects tokens of any length and accepts only a configured one.

use pursuit::service::handler::solve_problem;
use pursuit::service::{Service, ServiceConfig};
use pursuit::ValidationError;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_planner_panic_is_a_503_solver_failed_and_the_pool_recovers() {
    let config = ServiceConfig::default();
    let deadline = config.limits.solve_deadline;
    let service = Service::open(config).await.unwrap();
    let failure = service
        .solve_pool()
        .solve("potential", "request", || -> Result<(), ValidationError> {
            panic!("a planner bug")
        })
        .await
        .unwrap_err();
    let p = solve_problem(&failure, deadline);
    assert_eq!((p.status, p.code.as_str()), (503, "solver-failed"), "{p:?}");
    // The slot came back: a real request is solved afterwards.
    let body = json!({"pursuer": {"x": 0, "y": 0, "theta": 0},
                      "limits": {"v_max": 1, "omega_max": 2},
                      "goal": {"x": 2, "y": 1}, "planner": "potential"});
    let answer = service.plan(body.to_string().as_bytes()).await.unwrap();
    assert_eq!(answer["planner"], "potential");
    service.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_tokens_compare_whole() {
    let config = ServiceConfig {
        auth_tokens: vec!["s3cret-token".into(), "other".into()],
        ..ServiceConfig::default()
    };
    let service = Service::open(config).await.unwrap();
    assert!(service.authorize(Some("Bearer s3cret-token")).is_ok());
    assert!(service.authorize(Some("bearer other")).is_ok());
    for bad in [
        "Bearer s3cret-toke",
        "Bearer s3cret-token-and-more",
        "Bearer S3cret-token",
        "Bearer ",
        "Basic s3cret-token",
        "s3cret-token",
    ] {
        let p = service.authorize(Some(bad)).unwrap_err();
        assert_eq!(p.status, 401, "{bad}");
    }
    assert_eq!(service.authorize(None).unwrap_err().status, 401);
    service.shutdown().await;
}
