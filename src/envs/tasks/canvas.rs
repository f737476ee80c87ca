//! A 64×64 RGB frame (row = y, as the encoder reads frames) and the few shapes the tasks
//! draw: rectangles, discs, triangles, crosses and frames, all with integer geometry so a
//! picture is the same bytes on every machine.

pub const SIZE: usize = 64;

pub type Rgb = [u8; 3];

pub const BACKGROUND: Rgb = [24, 24, 32];

/// Colours far apart in RGB, so that symbols differ in colour as well as shape.
pub const PALETTE: [Rgb; 4] = [[230, 60, 50], [60, 200, 80], [70, 110, 240], [240, 210, 60]];

/// `c` at a third of its brightness: a symbol's background, so that the whole frame (not
/// only the shape's pixels) tells the symbols apart and a small encoder learns them fast.
pub fn dim(c: Rgb) -> Rgb {
    [c[0] / 3, c[1] / 3, c[2] / 3]
}

/// A symbol: its shape in its colour over its dimmed colour.
pub fn symbol(c: &mut Canvas, k: usize) {
    c.clear(dim(PALETTE[k]));
    c.shape(SHAPES[k], 8, 8, 48, PALETTE[k]);
}

/// The shapes symbols are drawn as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Square,
    Disc,
    Triangle,
    Cross,
}

pub const SHAPES: [Shape; 4] = [Shape::Square, Shape::Disc, Shape::Triangle, Shape::Cross];

pub struct Canvas {
    px: Vec<u8>,
}

impl Default for Canvas {
    fn default() -> Self {
        Canvas::new()
    }
}

impl Canvas {
    pub fn new() -> Canvas {
        let mut c = Canvas {
            px: vec![0; SIZE * SIZE * 3],
        };
        c.clear(BACKGROUND);
        c
    }

    /// (64, 64, 3) bytes.
    pub fn pixels(&self) -> &[u8] {
        &self.px
    }

    pub fn clear(&mut self, c: Rgb) {
        for p in self.px.chunks_exact_mut(3) {
            p.copy_from_slice(&c);
        }
    }

    fn put(&mut self, x: usize, y: usize, c: Rgb) {
        if x < SIZE && y < SIZE {
            let i = (y * SIZE + x) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills x0..x1 × y0..y1 (clipped to the frame).
    pub fn rect(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, c: Rgb) {
        for y in y0..y1.min(SIZE) {
            for x in x0..x1.min(SIZE) {
                self.put(x, y, c);
            }
        }
    }

    /// A `w`-pixel border inside x0..x1 × y0..y1.
    pub fn frame(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, w: usize, c: Rgb) {
        self.rect(x0, y0, x1, y0 + w, c);
        self.rect(x0, y1.saturating_sub(w), x1, y1, c);
        self.rect(x0, y0, x0 + w, y1, c);
        self.rect(x1.saturating_sub(w), y0, x1, y1, c);
    }

    /// `shape` filling the square of side `side` at (x0, y0).
    pub fn shape(&mut self, shape: Shape, x0: usize, y0: usize, side: usize, c: Rgb) {
        let s = side as i64;
        for dy in 0..s {
            for dx in 0..s {
                // Pixel centres relative to the square's centre, in half-pixels.
                let (u, v) = (2 * dx + 1 - s, 2 * dy + 1 - s);
                let inside = match shape {
                    Shape::Square => true,
                    Shape::Disc => u * u + v * v <= s * s,
                    // Apex at the top, base along the bottom edge.
                    Shape::Triangle => 2 * u.abs() <= 2 * dy + 1,
                    Shape::Cross => u.abs() * 3 <= s || v.abs() * 3 <= s,
                };
                if inside {
                    self.put(x0 + dx as usize, y0 + dy as usize, c);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(c: &Canvas, col: Rgb) -> usize {
        c.pixels().chunks_exact(3).filter(|p| *p == col).count()
    }

    #[test]
    fn shapes_cover_what_their_geometry_says() {
        let col = [255, 255, 255];
        let mut areas = Vec::new();
        for s in SHAPES {
            let mut c = Canvas::new();
            c.shape(s, 10, 10, 30, col);
            areas.push(count(&c, col));
        }
        // Square 900; disc ≈ π·15² ≈ 707; triangle ≈ 450; cross = two 10-wide bars = 500.
        assert_eq!(areas[0], 900);
        assert!((680..=730).contains(&areas[1]), "disc {}", areas[1]);
        assert!((430..=480).contains(&areas[2]), "triangle {}", areas[2]);
        assert!((480..=520).contains(&areas[3]), "cross {}", areas[3]);
    }

    #[test]
    fn drawing_is_clipped_to_the_frame() {
        let mut c = Canvas::new();
        c.rect(60, 60, 100, 100, [1, 2, 3]);
        assert_eq!(count(&c, [1, 2, 3]), 16);
        c.frame(0, 0, 64, 64, 2, [9, 9, 9]);
        assert_eq!(count(&c, [9, 9, 9]), 64 * 64 - 60 * 60);
    }
}
