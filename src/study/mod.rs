//! The thesis' case studies, reproduced by running the solvers: each study returns a
//! [`Table`] (printed as aligned text or JSON rows) and SVG plots as strings; only the
//! CLI writes files.
//!
//! | study | module | thesis |
//! |---|---|---|
//! | `path-search` | [`path_search`] | Table 2.1 |
//! | `intercept-weights` | [`intercept_weights`] | Tables 3.2/3.3 |
//! | [`guidance`] | `guidance` | Table 3.4 |
//! | `barrier-weights` | [`barrier_weights`] | chapter 5 weight table |
//! | `obstacle-methods` | [`obstacle_methods`] | chapters 4–5 comparison |
//! | [`observer`] | `observer` | chapter 6 case studies |
//! | [`tracking`] | `tracking` | chapter 6 controller gains |

pub mod barrier_weights;
pub mod guidance;
pub mod intercept_weights;
pub mod observer;
pub mod obstacle_methods;
pub mod path_search;
pub mod plot;
pub mod tracking;

use serde_json::{Map, Value};

/// A study's result: named columns and one JSON object per row.
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Map<String, Value>>,
    /// Notes printed under the text table (what the numbers mean, what to look for).
    pub notes: Vec<String>,
}

/// What a study produces.
#[derive(Debug, Clone, Default)]
pub struct StudyOutput {
    pub tables: Vec<Table>,
    /// `(file name, SVG document)` pairs.
    pub plots: Vec<(String, String)>,
}

impl StudyOutput {
    /// All rows of all tables, for `--json`.
    pub fn json_rows(&self) -> Value {
        Value::Array(
            self.tables
                .iter()
                .flat_map(|t| t.rows.iter().cloned().map(Value::Object))
                .collect(),
        )
    }
}

impl Table {
    /// A table with the given title and columns.
    pub fn new(title: &str, columns: &[&str]) -> Self {
        Self {
            title: title.into(),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            ..Default::default()
        }
    }

    /// Appends a row (a JSON object).
    pub fn push(&mut self, row: Value) {
        if let Value::Object(m) = row {
            self.rows.push(m);
        }
    }

    /// Renders the table as aligned text (numbers to 3 decimals, null as `—`).
    pub fn render(&self) -> String {
        let cell = |v: Option<&Value>| -> String {
            match v {
                None | Some(Value::Null) => "—".into(),
                Some(Value::Number(n)) => {
                    if n.is_f64() {
                        let x = n.as_f64().unwrap_or(f64::NAN);
                        if x != 0.0 && (x.abs() < 1e-3 || x.abs() >= 1e6) {
                            format!("{x:.3e}")
                        } else {
                            format!("{x:.3}")
                        }
                    } else {
                        n.to_string()
                    }
                }
                Some(Value::String(s)) => s.clone(),
                Some(v) => v.to_string(),
            }
        };
        let cells: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| self.columns.iter().map(|c| cell(r.get(c))).collect())
            .collect();
        let widths: Vec<usize> = self
            .columns
            .iter()
            .enumerate()
            .map(|(i, c)| {
                cells
                    .iter()
                    .map(|r| r[i].chars().count())
                    .chain(std::iter::once(c.chars().count()))
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let mut out = format!("{}\n", self.title);
        let line = |vals: &[String]| -> String {
            let parts: Vec<String> = vals
                .iter()
                .zip(&widths)
                .map(|(v, w)| format!("{v:>w$}", w = *w))
                .collect();
            format!("| {} |\n", parts.join(" | "))
        };
        out += &line(&self.columns);
        out += &format!(
            "|{}|\n",
            widths
                .iter()
                .map(|w| "-".repeat(w + 2))
                .collect::<Vec<_>>()
                .join("|")
        );
        for r in &cells {
            out += &line(r);
        }
        for n in &self.notes {
            out += &format!("{n}\n");
        }
        out
    }
}

/// The studies the CLI knows, by name.
pub const STUDIES: [&str; 7] = [
    "path-search",
    "intercept-weights",
    "guidance",
    "barrier-weights",
    "obstacle-methods",
    "observer",
    "tracking",
];

/// Runs the study `name`.
///
/// # Errors
/// Unknown study, a scenario file that cannot be read, or a study not built yet.
pub fn run(name: &str) -> anyhow::Result<StudyOutput> {
    match name {
        "path-search" => path_search::run(),
        "intercept-weights" => intercept_weights::run(),
        "guidance" => guidance::run(),
        "barrier-weights" => barrier_weights::run(),
        "obstacle-methods" => obstacle_methods::run(),
        "observer" => observer::run(),
        "tracking" => tracking::run(),
        _ => anyhow::bail!(
            "unknown or not yet available study `{name}`; studies: {}",
            STUDIES.join(", ")
        ),
    }
}
