//! Text in PNG figures with every glyph at its side bearing. plotters' ab_glyph drawing puts
//! each glyph's pixel box at the pen position and drops the glyph's left bearing, so labels
//! come out with uneven gaps ("MBRL+P T"); [`Glyphs`] wraps a bitmap backend, draws text
//! itself (the same layout box, so sizes and anchors are plotters'), and passes everything
//! else through. SVG keeps its `<text>`: a viewer sets it.

use ab_glyph::{Font, FontRef, ScaleFont};
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
};

/// A backend whose text is set by [`draw_glyphs`]; every other call goes to `inner`.
pub struct Glyphs<B> {
    inner: B,
    font: FontRef<'static>,
}

impl<B> Glyphs<B> {
    /// `inner` with text in the embedded DejaVu Sans (the figures' only family).
    pub fn new(inner: B) -> Glyphs<B> {
        let font = FontRef::try_from_slice(dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("embedded DejaVu Sans is a valid font"));
        Glyphs { inner, font }
    }
}

/// Calls `draw(x, y, coverage)` for every pixel of `text` at `size` px, the pen starting at
/// x = 0 with the baseline at y = size / 2 (where plotters puts it): glyph by glyph, each
/// outline at the pen position plus its own bearing, the pen advanced by the glyph's advance
/// and the pair's kerning.
pub fn draw_glyphs(font: &FontRef<'_>, size: f32, text: &str, mut draw: impl FnMut(i32, i32, f32)) {
    let scaled = font.as_scaled(size);
    let mut pen = 0f32;
    let mut prev = None;
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = prev {
            pen += scaled.kern(p, id);
        }
        prev = Some(id);
        let glyph = id.with_scale_and_position(size, ab_glyph::point(pen, size / 2.0));
        if let Some(outline) = scaled.outline_glyph(glyph) {
            let bounds = outline.px_bounds();
            let (x0, y0) = (bounds.min.x as i32, bounds.min.y as i32);
            outline.draw(|x, y, coverage| draw(x0 + x as i32, y0 + y as i32, coverage));
        }
        pen += scaled.h_advance(id);
    }
}

impl<B: DrawingBackend> DrawingBackend for Glyphs<B> {
    type ErrorType = B::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    /// As plotters' default (anchor, transform, clipping to the canvas) with the glyphs of
    /// [`draw_glyphs`].
    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let ((min_x, min_y), (max_x, max_y)) = style
            .layout_box(text)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        let (width, height) = (max_x - min_x, max_y - min_y);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let transform = style.transform();
        let (w, h) = self.get_size();
        let mut result = Ok(());
        draw_glyphs(&self.font, style.size() as f32, text, |x, y, coverage| {
            let (x, y) = transform.transform(x + dx - min_x, y + dy - min_y);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if result.is_ok() && x >= 0 && x < w as i32 && y >= 0 && y < h as i32 {
                let mixed = BackendColor {
                    alpha: color.alpha * f64::from(coverage),
                    rgb: color.rgb,
                };
                result = self.inner.draw_pixel((x, y), mixed);
            }
        });
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The leftmost and rightmost columns `draw_glyphs` inks for `text` at 24 px.
    fn ink(font: &FontRef<'_>, text: &str) -> (i32, i32) {
        let (mut lo, mut hi) = (i32::MAX, i32::MIN);
        draw_glyphs(font, 24.0, text, |x, _, coverage| {
            if coverage > 0.0 {
                lo = lo.min(x);
                hi = hi.max(x);
            }
        });
        (lo, hi)
    }

    /// The case that changed: "P" in "MBRL+PT". DejaVu's P has a left side bearing of about
    /// 2 px at 24 px; plotters inked it from the pen position (0), we from the bearing. A
    /// string's last glyph ends where it ends alone, moved by the advances before it.
    #[test]
    fn glyphs_keep_their_side_bearings() {
        let font = FontRef::try_from_slice(dejavu::sans::regular()).unwrap();
        let scaled = font.as_scaled(24.0);
        let p = scaled.glyph_id('P');
        let bearing = scaled.h_side_bearing(p);
        assert!(bearing >= 1.5, "P's bearing is {bearing} px");
        let (lo, _) = ink(&font, "P");
        assert!(
            (lo as f32 - bearing).abs() <= 1.0,
            "P inked from {lo}, bearing {bearing}"
        );
        let (_, t_alone) = ink(&font, "T");
        let (_, pt) = ink(&font, "PT");
        let shift = scaled.h_advance(p) + scaled.kern(p, scaled.glyph_id('T'));
        assert!(
            ((pt - t_alone) as f32 - shift).abs() <= 1.0,
            "T ends at {pt}, alone at {t_alone}, advance {shift}"
        );
    }
}
