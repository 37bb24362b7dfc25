use serde::{Deserialize, Serialize};

/// A regular grid of height-map vertices (docs/conventions.md): vertex (row r,
/// col c) is at x = x_min + c * cell, y = y_max - r * cell, so row 0 is the
/// far (+y) edge and images look like a photo from above.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Vertex rows.
    pub rows: u32,
    /// Vertex columns.
    pub cols: u32,
    /// Spacing between neighbouring vertices (metres).
    pub cell: f64,
    /// World x of column 0 (metres).
    pub x_min: f64,
    /// World y of row 0 (metres).
    pub y_max: f64,
}

impl Grid {
    /// The square grid of `resolution` x `resolution` vertices spanning a map
    /// square of side `size` whose lower-left corner is (x_min, y_min).
    pub fn square(x_min: f64, y_min: f64, size: f64, resolution: u32) -> Grid {
        Grid {
            rows: resolution,
            cols: resolution,
            cell: size / f64::from(resolution.max(2) - 1),
            x_min,
            y_max: y_min + size,
        }
    }

    /// Vertices.
    pub fn len(&self) -> usize {
        self.rows as usize * self.cols as usize
    }

    /// Whether the grid has no vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// World x of column `col`.
    pub fn x(&self, col: u32) -> f64 {
        self.x_min + f64::from(col) * self.cell
    }

    /// World y of row `row`.
    pub fn y(&self, row: u32) -> f64 {
        self.y_max - f64::from(row) * self.cell
    }

    /// World x of the last column.
    pub fn x_max(&self) -> f64 {
        self.x(self.cols - 1)
    }

    /// World y of the last row.
    pub fn y_min(&self) -> f64 {
        self.y(self.rows - 1)
    }

    /// Fractional (row, col) of a world point.
    pub fn to_grid(&self, x: f64, y: f64) -> (f64, f64) {
        ((self.y_max - y) / self.cell, (x - self.x_min) / self.cell)
    }

    /// The nearest vertex of a world point, if inside the grid.
    pub fn nearest(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let (r, c) = self.to_grid(x, y);
        let (r, c) = (r.round(), c.round());
        (r >= 0.0 && c >= 0.0 && r < f64::from(self.rows) && c < f64::from(self.cols)).then_some((r as u32, c as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_follows_conventions() {
        let g = Grid::square(-0.512, -0.512, 1.024, 1025);
        assert!((g.cell - 0.001).abs() < 1e-15);
        assert_eq!(g.x(0), -0.512);
        assert!((g.x_max() - 0.512).abs() < 1e-12);
        assert!((g.y(0) - 0.512).abs() < 1e-12);
        assert!((g.y_min() + 0.512).abs() < 1e-12);
        assert_eq!(g.nearest(g.x(17), g.y(33)), Some((33, 17)));
        assert_eq!(g.nearest(0.6, 0.0), None);
    }
}
