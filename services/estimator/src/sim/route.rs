//! A route for the simulated car: a latitude/longitude polyline driven along the odometer, so
//! every simulated sample has a position (as a GNSS receiver would give it, without its noise).

use crate::classify::Odometer;
use crate::{EstimatorError, Result};

/// Mean Earth radius (IUGG), m.
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// The built-in route: a closed loop of about 5.5 km (made up, city-sized), driven in laps.
pub const DEFAULT_ROUTE: [(f64, f64); 10] = [
    (45.1885, 5.7245),
    (45.1920, 5.7300),
    (45.1968, 5.7352),
    (45.1990, 5.7440),
    (45.1952, 5.7535),
    (45.1880, 5.7560),
    (45.1815, 5.7490),
    (45.1800, 5.7380),
    (45.1838, 5.7290),
    (45.1885, 5.7245),
];

/// Great-circle distance between two positions (haversine), m.
pub fn great_circle_m(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (la1, lo1) = (a.0.to_radians(), a.1.to_radians());
    let (la2, lo2) = (b.0.to_radians(), b.1.to_radians());
    let h = ((la2 - la1) / 2.0).sin().powi(2)
        + la1.cos() * la2.cos() * ((lo2 - lo1) / 2.0).sin().powi(2);
    2.0 * EARTH_RADIUS_M * h.sqrt().min(1.0).asin()
}

/// A polyline of positions with the distance along it to each vertex. Past its end the route
/// is driven again from its start (a closed route, last vertex = first, makes laps).
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// (lat_deg, lon_deg) of each vertex.
    points: Vec<(f64, f64)>,
    /// Distance along the route to each vertex, m (0 first, strictly increasing).
    along_m: Vec<f64>,
}

impl Route {
    /// A route through `points` (lat, lon in degrees): at least two, each in range, with
    /// consecutive points apart (a repeated vertex is refused, it would be a zero-length leg).
    pub fn new(points: &[(f64, f64)]) -> Result<Route> {
        if points.len() < 2 {
            return Err(EstimatorError::OutOfRange {
                name: "route points",
                value: points.len() as f64,
                expected: "at least 2 (lat, lon) points",
            });
        }
        for &(lat, lon) in points {
            if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
                return Err(EstimatorError::OutOfRange {
                    name: "route lat_deg",
                    value: lat,
                    expected: "-90..=90 degrees",
                });
            }
            if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
                return Err(EstimatorError::OutOfRange {
                    name: "route lon_deg",
                    value: lon,
                    expected: "-180..=180 degrees",
                });
            }
        }
        let mut along_m = Vec::with_capacity(points.len());
        along_m.push(0.0);
        for w in points.windows(2) {
            let leg = great_circle_m(w[0], w[1]);
            if leg < 0.01 {
                return Err(EstimatorError::OutOfRange {
                    name: "route leg length",
                    value: leg,
                    expected: "consecutive route points at least 1 cm apart",
                });
            }
            let last = along_m.last().copied().unwrap_or(0.0);
            along_m.push(last + leg);
        }
        Ok(Route {
            points: points.to_vec(),
            along_m,
        })
    }

    /// Length of one pass, m.
    pub fn length_m(&self) -> f64 {
        self.along_m.last().copied().unwrap_or(0.0)
    }

    /// The position `distance_m` along the route (laps beyond its length; 0 for a negative
    /// distance), linear between vertices.
    pub fn at(&self, distance_m: f64) -> (f64, f64) {
        let length = self.length_m();
        let d = if distance_m.is_finite() && distance_m > 0.0 {
            distance_m % length
        } else {
            0.0
        };
        let i = self
            .along_m
            .partition_point(|a| *a <= d)
            .clamp(1, self.points.len() - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        let f =
            ((d - self.along_m[i - 1]) / (self.along_m[i] - self.along_m[i - 1])).clamp(0.0, 1.0);
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    }
}

/// A car driving a [`Route`] along its odometer, with a position fix every `1 / gnss_hz` s of
/// drive time (on the drive clock's grid, so fixes do not drift over a long drive).
#[derive(Debug, Clone)]
pub struct RouteDriver {
    route: Route,
    period_s: f64,
    odometer: Odometer,
    next_t_s: f64,
}

impl RouteDriver {
    /// Drives `route` with `gnss_hz` fixes per second (> 0 and finite).
    pub fn new(route: Route, gnss_hz: f64) -> Result<RouteDriver> {
        if !(gnss_hz.is_finite() && gnss_hz > 0.0) {
            return Err(EstimatorError::OutOfRange {
                name: "gnss_hz",
                value: gnss_hz,
                expected: "> 0 fixes per second",
            });
        }
        Ok(RouteDriver {
            route,
            period_s: 1.0 / gnss_hz,
            odometer: Odometer::default(),
            next_t_s: f64::NEG_INFINITY,
        })
    }

    /// The sample at `t_s` with speed `v_mps` (in drive order): the fix due with it, if one is.
    pub fn fix(&mut self, t_s: f64, v_mps: f64) -> Option<(f64, f64)> {
        let x = self.odometer.advance(t_s, v_mps);
        if !t_s.is_finite() || t_s + 1e-9 < self.next_t_s {
            return None;
        }
        self.next_t_s = ((t_s / self.period_s + 1e-9).floor() + 1.0) * self.period_s;
        Some(self.route.at(x))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_degree_of_latitude_is_about_111_km() {
        let d = great_circle_m((45.0, 5.0), (46.0, 5.0));
        assert!((d - 111_195.0).abs() < 10.0, "{d}");
    }

    #[test]
    fn the_route_is_followed_by_distance_and_driven_in_laps() {
        let r = Route::new(&DEFAULT_ROUTE).unwrap();
        assert!(
            (4_000.0..7_000.0).contains(&r.length_m()),
            "{}",
            r.length_m()
        );
        assert_eq!(r.at(0.0), DEFAULT_ROUTE[0]);
        assert_eq!(r.at(-5.0), DEFAULT_ROUTE[0]);
        // Moving 10 m along the route moves the position by 10 m.
        for x in [3.0, 700.0, 2_500.0, 5_000.0] {
            let d = great_circle_m(r.at(x), r.at(x + 10.0));
            assert!((d - 10.0).abs() < 0.05, "at {x}: {d}");
        }
        let lap = r.length_m();
        let (a, b) = (r.at(123.0), r.at(lap + 123.0));
        assert!((a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9);
    }

    #[test]
    fn the_driver_fixes_at_its_rate_where_the_odometer_is() {
        let route = Route::new(&[(45.0, 5.0), (46.0, 5.0)]).unwrap();
        let mut d = RouteDriver::new(route.clone(), 10.0).unwrap();
        let mut fixes = Vec::new();
        for k in 0..1000 {
            let t = k as f64 * 0.005;
            if let Some(p) = d.fix(t, 20.0) {
                fixes.push((t, p));
            }
        }
        // 5 s at 10 Hz, one at each 0.1 s.
        assert_eq!(fixes.len(), 50);
        for (i, (t, p)) in fixes.iter().enumerate() {
            assert!((t - i as f64 * 0.1).abs() < 1e-9, "{t}");
            assert_eq!(*p, route.at(20.0 * t));
        }
        assert!(RouteDriver::new(route, 0.0).is_err());
    }

    #[test]
    fn bad_routes_are_refused() {
        assert!(Route::new(&[(45.0, 5.0)]).is_err());
        assert!(Route::new(&[(45.0, 5.0), (91.0, 5.0)]).is_err());
        assert!(Route::new(&[(45.0, 5.0), (45.0, 181.0)]).is_err());
        assert!(Route::new(&[(45.0, 5.0), (45.0, 5.0)]).is_err());
        assert!(Route::new(&[(f64::NAN, 5.0), (45.0, 5.0)]).is_err());
    }
}
