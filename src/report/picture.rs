//! One picture of the robot now, as the report's skeleton figure draws it (side view: forward
//! x against height z, the body outline and the four legs as polylines, the ground at z = 0),
//! into an RGB buffer: the frames of the Python environment's `render()`.

use plotters::prelude::*;

use crate::sim::Skeleton;

/// Metres of the world shown across the picture's width, centred on the body.
const SPAN_M: f64 = 0.5;
/// Height of the ground line from the bottom, as a share of the picture.
const GROUND_AT: f64 = 0.15;

/// The robot seen from its side, `width` × `height` pixels, row-major RGB (3 bytes a pixel).
/// The view follows the body along x; legs FL and RR (one diagonal pair of the trot) in one
/// colour, FR and RL in another, as the report's figures draw the pairs.
pub fn side_view(skeleton: &Skeleton, width: u32, height: u32) -> Vec<u8> {
    super::figure::register_font();
    let mut buf = vec![0u8; width as usize * height as usize * 3];
    {
        let root = super::text::Glyphs::new(BitMapBackend::with_buffer(&mut buf, (width, height)))
            .into_drawing_area();
        root.fill(&WHITE).expect("drawing into memory");
        let outline = &skeleton.outline;
        let centre = outline[..4].iter().map(|p| p[0]).sum::<f64>() / 4.0;
        let m_per_px = SPAN_M / width.max(1) as f64;
        let z0 = -GROUND_AT * height as f64 * m_per_px;
        let z1 = z0 + height as f64 * m_per_px;
        let x0 = centre - SPAN_M / 2.0;
        let mut chart = ChartBuilder::on(&root)
            .build_cartesian_2d(x0..x0 + SPAN_M, z0..z1)
            .expect("a non-empty range");
        let xz = |p: &[f64; 3]| (p[0], p[2]);
        let ground = BLACK.mix(0.6).stroke_width(2);
        chart
            .draw_series(LineSeries::new([(x0, 0.0), (x0 + SPAN_M, 0.0)], ground))
            .expect("drawing into memory");
        let body = super::figure::PALETTE[7].stroke_width(3);
        chart
            .draw_series(LineSeries::new(outline.iter().map(xz), body))
            .expect("drawing into memory");
        for (k, leg) in skeleton.legs.iter().enumerate() {
            // Legs FL, FR, RL, RR: pairs (FL, RR) and (FR, RL).
            let colour = super::figure::PALETTE[if k == 0 || k == 3 { 0 } else { 1 }];
            chart
                .draw_series(LineSeries::new(leg.iter().map(xz), colour.stroke_width(3)))
                .expect("drawing into memory");
        }
        root.present().expect("drawing into memory");
    }
    buf
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_robot_at_rest_is_drawn_above_the_ground_in_the_middle() {
        let robot = crate::robot::Robot::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/softq.toml"),
        )
        .unwrap();
        let sim = crate::sim::Sim::new(&robot);
        let (w, h) = (160, 120);
        let rgb = side_view(&sim.skeleton(), w, h);
        assert_eq!(rgb.len(), (w * h * 3) as usize);
        let px = |x: u32, y: u32| {
            let i = ((y * w + x) * 3) as usize;
            [rgb[i], rgb[i + 1], rgb[i + 2]]
        };
        let drawn = |x: u32, y: u32| px(x, y) != [255, 255, 255];
        // Something is drawn above the ground line, around the middle column; the corners
        // above it are white.
        let ground_row = h - (GROUND_AT * h as f64).round() as u32;
        assert!((0..ground_row - 2).any(|y| (w / 2 - 20..w / 2 + 20).any(|x| drawn(x, y))));
        assert!(!drawn(1, 1) && !drawn(w - 2, 1));
        // The ground is a line across.
        assert!((ground_row - 2..=ground_row + 2).any(|y| drawn(2, y) && drawn(w - 3, y)));
    }
}
