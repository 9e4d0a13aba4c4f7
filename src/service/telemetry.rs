//! Prometheus metrics of one service instance, served at `GET /metrics`.
//!
//! Each [`Telemetry`] owns its own [`PrometheusRecorder`] (no process-global recorder,
//! so several services — tests, the demo — can live in one process); metrics are
//! recorded through [`metrics::with_local_recorder`].
//!
//! | metric | kind | labels |
//! |---|---|---|
//! | `pursuit_http_requests_total` | counter | `route`, `method`, `status` |
//! | `pursuit_http_request_duration_seconds` | histogram | `route`, `method` |
//! | `pursuit_solve_duration_seconds` | histogram | `planner` (`intercept-time` for `/v1/intercept-time`), `source` (`request` / `replan`) |
//! | `pursuit_solves_total` | counter | `planner`, `source`, `outcome` (`ok`, `invalid`, `deadline-exceeded`, `overloaded`) |
//! | `pursuit_vehicles` | gauge | `mode` |
//! | `pursuit_replans_total` | counter | `mode` |
//! | `pursuit_deadline_misses_total` | counter | `source` |
//! | `pursuit_link_losses_total` | counter | `cause` (`liveliness`, `timeout`) |
//! | `pursuit_observations_total` | counter | `outcome` (`accepted`, `rejected`, `dropped`) |
//! | `pursuit_store_skipped_entries` | gauge | |
//! | `pursuit_actor_restarts_total` | counter | none (vehicle actors restarted after a panic) |
//! | `pursuit_replan_solve_seconds` | histogram | `start`: `warm` (the replanner answered from its warm state) or `cold` (a cold solve: first plan, reset, or a warm start it did not accept) |
//! | `pursuit_replan_stage_seconds` | histogram | `stage`: where a replan's time goes — `queue` (waiting for a replan worker: scheduling), `solve` (the planner), `serialize` (plan → JSON), `publish` (waiting for and doing the Zenoh put), `total` (observation received → plan put) |
//!
//! Label values are bounded: `method` is one of [`HTTP_METHODS`] or `other`, `route`
//! the matched route template or `unmatched`. [`Telemetry::spawn_upkeep`] drains the
//! histograms periodically (the recorder's upkeep), so they do not grow between scrapes.

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusRecorder};
use std::collections::BTreeMap;
use std::time::Duration;

/// Histogram buckets for request and solve durations (s).
const DURATION_BUCKETS: [f64; 14] = [
    0.0001, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
];

/// The modes a vehicle gauge is reported for (always all of them, zeros included).
pub const MODES: [&str; 5] = [
    "tracking",
    "avoiding",
    "intercepted",
    "stopped",
    "infeasible",
];

/// The `method` label values; any other method is recorded as `other`.
pub const HTTP_METHODS: [&str; 7] = ["GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"];

/// Default period of [`Telemetry::spawn_upkeep`].
pub const UPKEEP_PERIOD: Duration = Duration::from_secs(5);

/// The service's metrics registry.
pub struct Telemetry {
    recorder: PrometheusRecorder,
}

impl std::fmt::Debug for Telemetry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Telemetry")
    }
}

impl Default for Telemetry {
    fn default() -> Self {
        Self::new()
    }
}

impl Telemetry {
    /// A fresh registry with histogram buckets for every duration.
    pub fn new() -> Self {
        let builder = PrometheusBuilder::new();
        let builder = match builder.set_buckets(&DURATION_BUCKETS) {
            Ok(b) => b,
            Err(_) => PrometheusBuilder::new(),
        };
        let recorder = builder.build_recorder();
        let t = Self { recorder };
        t.with(|| {
            metrics::describe_counter!(
                "pursuit_http_requests_total",
                "HTTP requests by route, method and status"
            );
            metrics::describe_histogram!(
                "pursuit_http_request_duration_seconds",
                metrics::Unit::Seconds,
                "HTTP request latency by route"
            );
            metrics::describe_histogram!(
                "pursuit_solve_duration_seconds",
                metrics::Unit::Seconds,
                "Solve durations by planner"
            );
            metrics::describe_histogram!(
                "pursuit_replan_solve_seconds",
                metrics::Unit::Seconds,
                "Replan solve durations by start (warm or cold)"
            );
            metrics::describe_gauge!("pursuit_vehicles", "Registered vehicles by plan mode");
            metrics::describe_counter!("pursuit_replans_total", "Receding-horizon replans");
            metrics::describe_counter!(
                "pursuit_deadline_misses_total",
                "Solves that missed their deadline"
            );
            metrics::describe_counter!("pursuit_link_losses_total", "Vehicle link losses");
        });
        t
    }

    fn with<T>(&self, f: impl FnOnce() -> T) -> T {
        metrics::with_local_recorder(&self.recorder, f)
    }

    /// A vehicle actor panicked and was restarted.
    pub fn actor_restart(&self) {
        self.with(|| metrics::counter!("pursuit_actor_restarts_total").increment(1));
    }

    /// Drains the histograms into their buckets (the recorder's upkeep).
    pub fn run_upkeep(&self) {
        self.recorder.handle().run_upkeep();
    }

    /// Runs [`Self::run_upkeep`] every `period` on the current tokio runtime until the
    /// last other reference to `telemetry` is gone.
    ///
    /// # Panics
    /// Outside a tokio runtime.
    pub fn spawn_upkeep(
        telemetry: &std::sync::Arc<Self>,
        period: Duration,
    ) -> tokio::task::JoinHandle<()> {
        let weak = std::sync::Arc::downgrade(telemetry);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period.max(Duration::from_millis(1)));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            tick.tick().await;
            loop {
                tick.tick().await;
                match weak.upgrade() {
                    Some(t) => t.run_upkeep(),
                    None => break,
                }
            }
        })
    }

    /// One HTTP request answered.
    pub fn http_request(&self, route: &str, method: &str, status: u16, elapsed: Duration) {
        let method = HTTP_METHODS
            .into_iter()
            .find(|m| *m == method)
            .unwrap_or("other");
        let (route, method) = (route.to_string(), method.to_string());
        self.with(|| {
            metrics::counter!("pursuit_http_requests_total",
                "route" => route.clone(), "method" => method.clone(), "status" => status.to_string())
            .increment(1);
            metrics::histogram!("pursuit_http_request_duration_seconds",
                "route" => route, "method" => method)
            .record(elapsed.as_secs_f64());
        });
    }

    /// One solve finished (or was abandoned) with `outcome`.
    pub fn solve(&self, planner: &str, source: &str, outcome: &str, elapsed: Option<Duration>) {
        let (planner, source, outcome) =
            (planner.to_string(), source.to_string(), outcome.to_string());
        self.with(|| {
            if let Some(e) = elapsed {
                metrics::histogram!("pursuit_solve_duration_seconds",
                    "planner" => planner.clone(), "source" => source.clone())
                .record(e.as_secs_f64());
            }
            if outcome == "deadline-exceeded" {
                metrics::counter!("pursuit_deadline_misses_total", "source" => source.clone())
                    .increment(1);
            }
            metrics::counter!("pursuit_solves_total",
                "planner" => planner, "source" => source, "outcome" => outcome)
            .increment(1);
        });
    }

    /// A replan spent `elapsed` in `stage` (see the module table).
    pub fn stage(&self, stage: &'static str, elapsed: Duration) {
        self.with(|| {
            metrics::histogram!("pursuit_replan_stage_seconds", "stage" => stage)
                .record(elapsed.as_secs_f64());
        });
    }

    /// A replan's solve took `elapsed`, started `warm` or cold.
    pub fn replan_solve(&self, warm: bool, elapsed: Duration) {
        let start = if warm { "warm" } else { "cold" };
        self.with(|| {
            metrics::histogram!("pursuit_replan_solve_seconds", "start" => start)
                .record(elapsed.as_secs_f64());
        });
    }

    /// A replan published a plan in `mode`.
    pub fn replan(&self, mode: &str) {
        let mode = mode.to_string();
        self.with(|| metrics::counter!("pursuit_replans_total", "mode" => mode).increment(1));
    }

    /// A vehicle lost its link (`liveliness` or `timeout`).
    pub fn link_loss(&self, cause: &str) {
        let cause = cause.to_string();
        self.with(|| metrics::counter!("pursuit_link_losses_total", "cause" => cause).increment(1));
    }

    /// An observation was `accepted`, `rejected` (invalid) or `dropped` (overload).
    pub fn observation(&self, outcome: &str) {
        let outcome = outcome.to_string();
        self.with(|| {
            metrics::counter!("pursuit_observations_total", "outcome" => outcome).increment(1)
        });
    }

    /// Database entries skipped at start (corrupt or unknown), kept in the file.
    pub fn store_skipped(&self, n: usize) {
        self.with(|| metrics::gauge!("pursuit_store_skipped_entries").set(n as f64));
    }

    /// Renders the Prometheus text exposition, with the vehicles-by-mode gauge set from
    /// `modes` first (every mode of [`MODES`] appears, zero when absent).
    pub fn render(&self, modes: &BTreeMap<String, usize>) -> String {
        self.with(|| {
            for m in MODES {
                let n = modes.get(m).copied().unwrap_or(0);
                metrics::gauge!("pursuit_vehicles", "mode" => m).set(n as f64);
            }
            metrics::counter!("pursuit_link_losses_total", "cause" => "timeout").increment(0);
            metrics::counter!("pursuit_link_losses_total", "cause" => "liveliness").increment(0);
            metrics::counter!("pursuit_deadline_misses_total", "source" => "request").increment(0);
            metrics::counter!("pursuit_deadline_misses_total", "source" => "replan").increment(0);
        });
        self.recorder.handle().render()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_independent_registries() {
        let a = Telemetry::new();
        let b = Telemetry::new();
        a.http_request("/v1/plan", "POST", 200, Duration::from_millis(3));
        a.solve("intercept", "request", "ok", Some(Duration::from_millis(2)));
        a.link_loss("timeout");
        let mut modes = BTreeMap::new();
        modes.insert("tracking".to_string(), 2);
        let text = a.render(&modes);
        assert!(text.contains("pursuit_http_requests_total{"));
        assert!(text.contains("route=\"/v1/plan\""));
        assert!(text.contains("pursuit_solve_duration_seconds_bucket"));
        assert!(text.contains("pursuit_vehicles{mode=\"tracking\"} 2"));
        assert!(text.contains("pursuit_link_losses_total{cause=\"timeout\"} 1"));
        let other = b.render(&BTreeMap::new());
        assert!(!other.contains("route=\"/v1/plan\""));
        assert!(other.contains("pursuit_vehicles{mode=\"tracking\"} 0"));
    }

    #[test]
    fn method_label_values_are_bounded() {
        let t = Telemetry::new();
        for m in ["GET", "BREW", "X-ATTACKER-1", "X-ATTACKER-2", "get"] {
            t.http_request("unmatched", m, 405, Duration::from_millis(1));
        }
        let text = t.render(&BTreeMap::new());
        assert!(text.contains("method=\"GET\""), "{text}");
        assert!(
            !text.contains("BREW") && !text.contains("ATTACKER"),
            "{text}"
        );
        assert!(
            text.contains("method=\"other\",status=\"405\"} 4"),
            "{text}"
        );
    }

    #[tokio::test(flavor = "current_thread")]
    async fn upkeep_runs_until_the_registry_is_dropped() {
        let t = std::sync::Arc::new(Telemetry::new());
        t.solve("intercept", "request", "ok", Some(Duration::from_millis(2)));
        let task = Telemetry::spawn_upkeep(&t, Duration::from_millis(10));
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(!task.is_finished());
        let text = t.render(&BTreeMap::new());
        assert!(
            text.contains(
                "pursuit_solve_duration_seconds_count{planner=\"intercept\",source=\"request\"} 1"
            ),
            "{text}"
        );
        drop(t);
        tokio::time::timeout(Duration::from_secs(10), task)
            .await
            .expect("the upkeep task ends with its registry")
            .unwrap();
    }
}
