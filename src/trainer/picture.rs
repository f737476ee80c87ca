//! An RGB picture to draw curves and frame grids on, written as PNG: lines, rectangles
//! and text from `embedded-graphics` (its fonts are compiled in, so no system font is
//! needed and the binary stays self-contained).

use crate::error::{Error, Result};
use embedded_graphics::mono_font::ascii::{FONT_6X10, FONT_7X13};
use embedded_graphics::mono_font::{MonoFont, MonoTextStyle};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::*;
use embedded_graphics::primitives::{Line, PrimitiveStyle, Rectangle};
use embedded_graphics::text::{Alignment, Baseline, Text, TextStyleBuilder};
use std::path::Path;

pub type Rgb = [u8; 3];

/// Where a text's anchor point sits on it: its left end, centre or right end (top edge).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    Left,
    Center,
    Right,
}

/// Text sizes: `Small` (6×10 pixels a character) for ticks and labels, `Large` (7×13) for
/// titles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextSize {
    Small,
    Large,
}

pub struct Picture {
    pub w: usize,
    pub h: usize,
    px: Vec<u8>,
}

fn font(size: TextSize) -> &'static MonoFont<'static> {
    match size {
        TextSize::Small => &FONT_6X10,
        TextSize::Large => &FONT_7X13,
    }
}

fn color(c: Rgb) -> Rgb888 {
    Rgb888::new(c[0], c[1], c[2])
}

impl Picture {
    pub fn new(w: usize, h: usize, background: Rgb) -> Picture {
        Picture {
            w,
            h,
            px: background.repeat(w * h),
        }
    }

    pub fn width(&self) -> usize {
        self.w
    }

    pub fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A line `width` pixels wide.
    pub fn line(&mut self, a: (i64, i64), b: (i64, i64), c: Rgb, width: u32) {
        let _ = Line::new(
            Point::new(a.0 as i32, a.1 as i32),
            Point::new(b.0 as i32, b.1 as i32),
        )
        .into_styled(PrimitiveStyle::with_stroke(color(c), width))
        .draw(self);
    }

    /// A filled rectangle with its top-left corner at (x, y).
    pub fn rect(&mut self, x: i64, y: i64, w: u32, h: u32, c: Rgb) {
        let _ = Rectangle::new(Point::new(x as i32, y as i32), Size::new(w, h))
            .into_styled(PrimitiveStyle::with_fill(color(c)))
            .draw(self);
    }

    /// How many pixels wide `s` is drawn at `size` (the fonts are monospaced).
    pub fn text_width(s: &str, size: TextSize) -> i64 {
        let font = font(size);
        let advance = font.character_size.width + font.character_spacing;
        s.chars().count() as i64 * advance as i64
    }

    /// `s` with the top of its anchor at (x, y).
    pub fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb, anchor: Anchor, size: TextSize) {
        let font = font(size);
        let style = TextStyleBuilder::new()
            .alignment(match anchor {
                Anchor::Left => Alignment::Left,
                Anchor::Center => Alignment::Center,
                Anchor::Right => Alignment::Right,
            })
            .baseline(Baseline::Top)
            .build();
        let _ = Text::with_text_style(
            s,
            Point::new(x as i32, y as i32),
            MonoTextStyle::new(font, color(c)),
            style,
        )
        .draw(self);
    }

    /// Copies a `w`×`h` RGB image (row-major bytes) with its top-left corner at (x, y).
    pub fn blit(&mut self, x: usize, y: usize, w: usize, h: usize, src: &[u8]) {
        for r in 0..h.min(self.h.saturating_sub(y)) {
            let n = w.min(self.w.saturating_sub(x));
            let d = ((y + r) * self.w + x) * 3;
            self.px[d..d + n * 3].copy_from_slice(&src[r * w * 3..(r * w + n) * 3]);
        }
    }

    /// `blit` with each source pixel drawn as a `scale`×`scale` block (nearest neighbour).
    #[allow(clippy::too_many_arguments)]
    pub fn blit_scaled(
        &mut self,
        x: usize,
        y: usize,
        w: usize,
        h: usize,
        src: &[u8],
        scale: usize,
    ) {
        for r in 0..h * scale {
            let yy = y + r;
            if yy >= self.h {
                break;
            }
            for c in 0..(w * scale).min(self.w.saturating_sub(x)) {
                let s = ((r / scale) * w + c / scale) * 3;
                let d = (yy * self.w + x + c) * 3;
                self.px[d..d + 3].copy_from_slice(&src[s..s + 3]);
            }
        }
    }

    /// The pixels, row-major RGB bytes.
    pub fn pixels(&self) -> &[u8] {
        &self.px
    }

    pub fn save_png(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path)
            .map_err(|e| Error::Invalid(format!("--out {}: {e}", path.display())))?;
        let mut enc =
            png::Encoder::new(std::io::BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        enc.write_header()
            .and_then(|mut w| w.write_image_data(&self.px))
            .map_err(|e| Error::Invalid(format!("writing {}: {e}", path.display())))
    }
}

impl OriginDimensions for Picture {
    fn size(&self) -> Size {
        Size::new(self.w as u32, self.h as u32)
    }
}

impl DrawTarget for Picture {
    type Color = Rgb888;
    type Error = std::convert::Infallible;

    fn draw_iter<I>(&mut self, pixels: I) -> std::result::Result<(), Self::Error>
    where
        I: IntoIterator<Item = Pixel<Self::Color>>,
    {
        for Pixel(p, c) in pixels {
            self.set(p.x as i64, p.y as i64, [c.r(), c.g(), c.b()]);
        }
        Ok(())
    }
}
