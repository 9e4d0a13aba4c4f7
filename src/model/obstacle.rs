//! Obstacles: circles or polygons, optionally moving at a constant velocity, and the
//! *representative obstacle* of chapter 4 — a circle centred at the polygon's area
//! centroid whose radius is the distance to the farthest vertex, plus a buffer (safety
//! margin).
//!
//! Two distances are offered and must not be confused:
//! - [`Obstacle::boundary_distance`]: signed distance to the *true* boundary (negative
//!   inside). Metrics (`min_clearance`, `collisions`) use this one.
//! - [`Obstacle::representative_distance`]: signed distance to the representative
//!   circle including its buffer. Planners avoid this one.

use super::Vec2;
use crate::error::{bounded, in_range, ValidationError, MAX_COORDINATE, MAX_SPEED};
use serde::{Deserialize, Serialize};

/// Default safety buffer added to every representative obstacle (m).
pub const DEFAULT_BUFFER: f64 = 0.1;
/// Most vertices accepted in one polygon.
pub const MAX_POLYGON_VERTICES: usize = 64;

/// Geometry of an obstacle at `t = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "shape", rename_all = "lowercase")]
pub enum Shape {
    /// A disc centred at `(x, y)` with `radius` (m).
    Circle {
        #[schema(minimum = -1e6, maximum = 1e6)]
        x: f64,
        #[schema(minimum = -1e6, maximum = 1e6)]
        y: f64,
        #[schema(exclusive_minimum = 0.0, maximum = 1e6)]
        radius: f64,
    },
    /// A simple polygon, vertices in order (either orientation), m.
    Polygon {
        #[schema(min_items = 3, max_items = 64)]
        vertices: Vec<[f64; 2]>,
    },
}

/// An obstacle: its shape at `t = 0`, an optional constant velocity and a buffer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Obstacle {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    #[serde(flatten)]
    pub shape: Shape,
    #[serde(default)]
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub vx: f64,
    #[serde(default)]
    #[schema(minimum = -1e3, maximum = 1e3)]
    pub vy: f64,
    /// Safety margin added to the representative radius (m); default [`DEFAULT_BUFFER`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1e6)]
    pub buffer: Option<f64>,
}

impl Obstacle {
    /// A static circle with the default buffer.
    pub fn circle(x: f64, y: f64, radius: f64) -> Self {
        Self {
            id: None,
            shape: Shape::Circle { x, y, radius },
            vx: 0.0,
            vy: 0.0,
            buffer: None,
        }
    }

    /// A static polygon with the default buffer.
    pub fn polygon(vertices: Vec<[f64; 2]>) -> Self {
        Self {
            id: None,
            shape: Shape::Polygon { vertices },
            vx: 0.0,
            vy: 0.0,
            buffer: None,
        }
    }

    /// The same obstacle moving at `(vx, vy)`.
    pub fn moving(mut self, vx: f64, vy: f64) -> Self {
        self.vx = vx;
        self.vy = vy;
        self
    }

    /// The same obstacle with an explicit buffer.
    pub fn with_buffer(mut self, buffer: f64) -> Self {
        self.buffer = Some(buffer);
        self
    }

    /// Checks geometry, velocity and buffer.
    ///
    /// # Errors
    /// [`ValidationError`] naming the field: non-finite numbers, non-positive radius,
    /// fewer than three or more than [`MAX_POLYGON_VERTICES`] vertices, zero area, or a
    /// self-intersecting polygon.
    pub fn validate(&self) -> Result<(), ValidationError> {
        bounded("vx", self.vx, MAX_SPEED)?;
        bounded("vy", self.vy, MAX_SPEED)?;
        if let Some(b) = self.buffer {
            in_range("buffer", b, 0.0, MAX_COORDINATE)?;
        }
        match &self.shape {
            Shape::Circle { x, y, radius } => {
                bounded("x", *x, MAX_COORDINATE)?;
                bounded("y", *y, MAX_COORDINATE)?;
                if in_range("radius", *radius, 0.0, MAX_COORDINATE)? <= 0.0 {
                    return Err(ValidationError::new("radius", "must be > 0"));
                }
            }
            Shape::Polygon { vertices } => {
                if vertices.len() < 3 {
                    return Err(ValidationError::new(
                        "vertices",
                        "a polygon needs at least 3 vertices",
                    ));
                }
                if vertices.len() > MAX_POLYGON_VERTICES {
                    return Err(ValidationError::new(
                        "vertices",
                        format!("at most {MAX_POLYGON_VERTICES} vertices"),
                    ));
                }
                for (i, v) in vertices.iter().enumerate() {
                    if !v.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORDINATE) {
                        return Err(ValidationError::new(
                            format!("vertices[{i}]"),
                            format!("must be finite numbers within [-{MAX_COORDINATE:e}, {MAX_COORDINATE:e}]"),
                        ));
                    }
                }
                let area = signed_area(vertices);
                let scale = vertices
                    .iter()
                    .map(|v| v[0].abs().max(v[1].abs()))
                    .fold(1.0_f64, f64::max);
                if area.abs() <= 1e-12 * scale * scale {
                    return Err(ValidationError::new(
                        "vertices",
                        "degenerate polygon (zero area)",
                    ));
                }
                if self_intersects(vertices) {
                    return Err(ValidationError::new(
                        "vertices",
                        "polygon edges intersect (not a simple polygon)",
                    ));
                }
            }
        }
        Ok(())
    }

    /// Velocity (m/s).
    pub fn velocity(&self) -> Vec2 {
        Vec2::new(self.vx, self.vy)
    }

    /// The buffer in force (m).
    pub fn buffer(&self) -> f64 {
        self.buffer.unwrap_or(DEFAULT_BUFFER)
    }

    /// Centre of the representative circle at `t = 0` (the area centroid for polygons).
    pub fn center0(&self) -> Vec2 {
        match &self.shape {
            Shape::Circle { x, y, .. } => Vec2::new(*x, *y),
            Shape::Polygon { vertices } => area_centroid(vertices),
        }
    }

    /// The same obstacle re-based so that its `t = 0` is this obstacle's time `dt` (s):
    /// a moving one advances along its velocity, a static one is unchanged.
    pub fn shifted(&self, dt: f64) -> Self {
        let (dx, dy) = (self.vx * dt, self.vy * dt);
        let mut o = self.clone();
        if dx == 0.0 && dy == 0.0 {
            return o;
        }
        o.shape = match &self.shape {
            Shape::Circle { x, y, radius } => Shape::Circle {
                x: x + dx,
                y: y + dy,
                radius: *radius,
            },
            Shape::Polygon { vertices } => Shape::Polygon {
                vertices: vertices.iter().map(|v| [v[0] + dx, v[1] + dy]).collect(),
            },
        };
        o
    }

    /// Centre of the representative circle at time `t` (s).
    pub fn center(&self, t: f64) -> Vec2 {
        self.center0() + self.velocity() * t
    }

    /// Radius of the representative circle *without* the buffer (m): the radius, or the
    /// distance from the centroid to the farthest vertex.
    pub fn body_radius(&self) -> f64 {
        match &self.shape {
            Shape::Circle { radius, .. } => *radius,
            Shape::Polygon { vertices } => {
                let c = area_centroid(vertices);
                vertices
                    .iter()
                    .map(|v| (Vec2::new(v[0], v[1]) - c).norm())
                    .fold(0.0, f64::max)
            }
        }
    }

    /// Radius of the representative obstacle: body radius plus buffer (m).
    pub fn representative_radius(&self) -> f64 {
        self.body_radius() + self.buffer()
    }

    /// Signed distance from `p` to the representative circle (with buffer) at time `t`;
    /// negative inside.
    pub fn representative_distance(&self, p: Vec2, t: f64) -> f64 {
        (p - self.center(t)).norm() - self.representative_radius()
    }

    /// Signed distance from `p` to the *true* boundary at time `t` (m); negative inside.
    pub fn boundary_distance(&self, p: Vec2, t: f64) -> f64 {
        let shift = self.velocity() * t;
        match &self.shape {
            Shape::Circle { x, y, radius } => (p - Vec2::new(*x, *y) - shift).norm() - radius,
            Shape::Polygon { vertices } => {
                let q = p - shift;
                let n = vertices.len();
                let mut d = f64::INFINITY;
                let mut inside = false;
                for i in 0..n {
                    let a = Vec2::new(vertices[i][0], vertices[i][1]);
                    let b = Vec2::new(vertices[(i + 1) % n][0], vertices[(i + 1) % n][1]);
                    d = d.min(point_segment_distance(q, a, b));
                    if (a.y > q.y) != (b.y > q.y) {
                        let xi = a.x + (q.y - a.y) * (b.x - a.x) / (b.y - a.y);
                        if q.x < xi {
                            inside = !inside;
                        }
                    }
                }
                if inside {
                    -d
                } else {
                    d
                }
            }
        }
    }

    /// The label used in reports: the `id`, or `#index`.
    pub fn label(&self, index: usize) -> String {
        self.id.clone().unwrap_or_else(|| format!("#{index}"))
    }
}

/// Shoelace signed area (positive for counter-clockwise vertices).
pub fn signed_area(vertices: &[[f64; 2]]) -> f64 {
    let n = vertices.len();
    let mut a = 0.0;
    for i in 0..n {
        let p = vertices[i];
        let q = vertices[(i + 1) % n];
        a += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * a
}

/// Area centroid of a simple polygon.
pub fn area_centroid(vertices: &[[f64; 2]]) -> Vec2 {
    let n = vertices.len();
    let a = signed_area(vertices);
    if a.abs() < 1e-300 {
        let s = vertices
            .iter()
            .fold(Vec2::zeros(), |acc, v| acc + Vec2::new(v[0], v[1]));
        return s / n.max(1) as f64;
    }
    let (mut cx, mut cy) = (0.0, 0.0);
    for i in 0..n {
        let p = vertices[i];
        let q = vertices[(i + 1) % n];
        let cross = p[0] * q[1] - q[0] * p[1];
        cx += (p[0] + q[0]) * cross;
        cy += (p[1] + q[1]) * cross;
    }
    Vec2::new(cx / (6.0 * a), cy / (6.0 * a))
}

/// Euclidean distance from `p` to the segment `[a, b]`.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return (p - a).norm();
    }
    let s = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    (p - (a + ab * s)).norm()
}

fn segments_intersect(p1: Vec2, p2: Vec2, q1: Vec2, q2: Vec2) -> bool {
    fn orient(a: Vec2, b: Vec2, c: Vec2) -> f64 {
        (b - a).perp(&(c - a))
    }
    let d1 = orient(q1, q2, p1);
    let d2 = orient(q1, q2, p2);
    let d3 = orient(p1, p2, q1);
    let d4 = orient(p1, p2, q2);
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
}

fn self_intersects(vertices: &[[f64; 2]]) -> bool {
    let n = vertices.len();
    let v = |i: usize| Vec2::new(vertices[i % n][0], vertices[i % n][1]);
    for i in 0..n {
        for j in (i + 2)..n {
            if i == 0 && j == n - 1 {
                continue; // adjacent through the closing edge
            }
            if segments_intersect(v(i), v(i + 1), v(j), v(j + 1)) {
                return true;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_representative() {
        let o = Obstacle::polygon(vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
            .with_buffer(0.1);
        o.validate().unwrap();
        assert!((o.center0() - Vec2::new(1.0, 1.0)).norm() < 1e-12);
        assert!((o.body_radius() - 2f64.sqrt()).abs() < 1e-12);
        assert!((o.representative_radius() - 2f64.sqrt() - 0.1).abs() < 1e-12);
        assert!((o.boundary_distance(Vec2::new(1.0, 1.0), 0.0) + 1.0).abs() < 1e-12);
        assert!((o.boundary_distance(Vec2::new(3.0, 1.0), 0.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn area_centroid_not_vertex_mean() {
        // An L-shape: vertex mean differs from the area centroid.
        let v = vec![
            [0.0, 0.0],
            [3.0, 0.0],
            [3.0, 1.0],
            [1.0, 1.0],
            [1.0, 3.0],
            [0.0, 3.0],
        ];
        let c = area_centroid(&v);
        // Two rectangles: 3x1 centred (1.5,0.5) and 1x2 centred (0.5,2): area 3 and 2.
        let expect = (Vec2::new(1.5, 0.5) * 3.0 + Vec2::new(0.5, 2.0) * 2.0) / 5.0;
        assert!((c - expect).norm() < 1e-12);
    }

    #[test]
    fn degenerate_polygons_rejected() {
        let line = Obstacle::polygon(vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]);
        assert_eq!(line.validate().unwrap_err().field, "vertices");
        let bow = Obstacle::polygon(vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]);
        assert_eq!(bow.validate().unwrap_err().field, "vertices");
        let two = Obstacle::polygon(vec![[0.0, 0.0], [1.0, 1.0]]);
        assert_eq!(two.validate().unwrap_err().field, "vertices");
        let nan = Obstacle::circle(0.0, f64::NAN, 1.0);
        assert_eq!(nan.validate().unwrap_err().field, "y");
        let neg = Obstacle::circle(0.0, 0.0, -1.0);
        assert_eq!(neg.validate().unwrap_err().field, "radius");
    }

    #[test]
    fn moving_circle_distance() {
        let o = Obstacle::circle(0.0, 0.0, 0.5).moving(1.0, 0.0);
        assert!((o.boundary_distance(Vec2::new(2.0, 0.0), 2.0) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn wire_format_round_trip() {
        let j = r#"{"shape":"polygon","vertices":[[0,0],[1,0],[0,1]],"id":"w","vx":0.1}"#;
        let o: Obstacle = serde_json::from_str(j).unwrap();
        assert_eq!(o.id.as_deref(), Some("w"));
        let j = r#"{"shape":"circle","x":1,"y":2,"radius":0.3,"buffer":0.05}"#;
        let o: Obstacle = serde_json::from_str(j).unwrap();
        assert_eq!(o.buffer(), 0.05);
    }
}
