//! OpenSimplex 3-D noise (Kurt Spencer, 2014), as the `opensimplex` Python package 0.4
//! computes it: the same permutation from the seed, the same branch structure and the same
//! order of floating-point operations, so worlds match bit for bit (spec crafter.md §2.2).
//! Translated from the package's MIT-licensed `internals.py`.

const STRETCH3: f64 = -1.0 / 6.0;
const SQUISH3: f64 = 1.0 / 3.0;
const NORM3: f64 = 103.0;

const GRADIENTS3: [i64; 72] = [
    -11, 4, 4, -4, 11, 4, -4, 4, 11, 11, 4, 4, 4, 11, 4, 4, 4, 11, -11, -4, 4, -4, -11, 4, -4, -4,
    11, 11, -4, 4, 4, -11, 4, 4, -4, 11, -11, 4, -4, -4, 11, -4, -4, 4, -11, 11, 4, -4, 4, 11, -4,
    4, 4, -11, -11, -4, -4, -4, -11, -4, -4, -4, -11, 11, -4, -4, 4, -11, -4, 4, -4, -11,
];

pub struct OpenSimplex {
    perm: [i64; 256],
    grad_index: [i64; 256],
}

impl OpenSimplex {
    pub fn new(seed: i64) -> OpenSimplex {
        let lcg = |s: i64| {
            s.wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407)
        };
        let mut perm = [0i64; 256];
        let mut grad_index = [0i64; 256];
        let mut source: [i64; 256] = std::array::from_fn(|i| i as i64);
        let mut s = lcg(lcg(lcg(seed)));
        for i in (0..256usize).rev() {
            s = lcg(s);
            // Python big-int floor modulo of the unwrapped s + 31.
            let r = ((s as i128 + 31).rem_euclid(i as i128 + 1)) as usize;
            perm[i] = source[r];
            grad_index[i] = (perm[i] % 24) * 3;
            source[r] = source[i];
        }
        OpenSimplex { perm, grad_index }
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn extrapolate(&self, xsb: i64, ysb: i64, zsb: i64, dx: f64, dy: f64, dz: f64) -> f64 {
        let p = &self.perm;
        let a = p[(xsb & 0xFF) as usize];
        let b = p[((a + ysb) & 0xFF) as usize];
        let index = self.grad_index[((b + zsb) & 0xFF) as usize] as usize;
        let (g1, g2, g3) = (
            GRADIENTS3[index],
            GRADIENTS3[index + 1],
            GRADIENTS3[index + 2],
        );
        g1 as f64 * dx + g2 as f64 * dy + g3 as f64 * dz
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn contrib(&self, value: &mut f64, xsb: i64, ysb: i64, zsb: i64, dx: f64, dy: f64, dz: f64) {
        let mut attn = 2.0 - dx * dx - dy * dy - dz * dz;
        if attn > 0.0 {
            attn *= attn;
            *value += attn * attn * self.extrapolate(xsb, ysb, zsb, dx, dy, dz);
        }
    }

    /// noise3(x, y, z) in about [−1, 1].
    pub fn noise3(&self, x: f64, y: f64, z: f64) -> f64 {
        let stretch_offset = (x + y + z) * STRETCH3;
        let xs = x + stretch_offset;
        let ys = y + stretch_offset;
        let zs = z + stretch_offset;
        let xsb = xs.floor() as i64;
        let ysb = ys.floor() as i64;
        let zsb = zs.floor() as i64;
        let squish_offset = (xsb + ysb + zsb) as f64 * SQUISH3;
        let xb = xsb as f64 + squish_offset;
        let yb = ysb as f64 + squish_offset;
        let zb = zsb as f64 + squish_offset;
        let xins = xs - xsb as f64;
        let yins = ys - ysb as f64;
        let zins = zs - zsb as f64;
        let in_sum = xins + yins + zins;
        let mut dx0 = x - xb;
        let mut dy0 = y - yb;
        let mut dz0 = z - zb;
        let mut value = 0.0f64;
        let (xsv_ext0, xsv_ext1, ysv_ext0, ysv_ext1, zsv_ext0, zsv_ext1);
        let (dx_ext0, dx_ext1, dy_ext0, dy_ext1, dz_ext0, dz_ext1);

        if in_sum <= 1.0 {
            // Inside the tetrahedron at (0,0,0).
            let mut a_point = 0x01;
            let mut a_score = xins;
            let mut b_point = 0x02;
            let mut b_score = yins;
            if a_score >= b_score && zins > b_score {
                b_score = zins;
                b_point = 0x04;
            } else if a_score < b_score && zins > a_score {
                a_score = zins;
                a_point = 0x04;
            }
            let wins = 1.0 - in_sum;
            if wins > a_score || wins > b_score {
                let c = if b_score > a_score { b_point } else { a_point };
                if c & 0x01 == 0 {
                    xsv_ext0 = xsb - 1;
                    xsv_ext1 = xsb;
                    dx_ext0 = dx0 + 1.0;
                    dx_ext1 = dx0;
                } else {
                    xsv_ext0 = xsb + 1;
                    xsv_ext1 = xsb + 1;
                    dx_ext0 = dx0 - 1.0;
                    dx_ext1 = dx0 - 1.0;
                }
                if c & 0x02 == 0 {
                    let (mut y0, mut y1) = (ysb, ysb);
                    let (mut d0, mut d1) = (dy0, dy0);
                    if c & 0x01 == 0 {
                        y1 -= 1;
                        d1 += 1.0;
                    } else {
                        y0 -= 1;
                        d0 += 1.0;
                    }
                    ysv_ext0 = y0;
                    ysv_ext1 = y1;
                    dy_ext0 = d0;
                    dy_ext1 = d1;
                } else {
                    ysv_ext0 = ysb + 1;
                    ysv_ext1 = ysb + 1;
                    dy_ext0 = dy0 - 1.0;
                    dy_ext1 = dy0 - 1.0;
                }
                if c & 0x04 == 0 {
                    zsv_ext0 = zsb;
                    zsv_ext1 = zsb - 1;
                    dz_ext0 = dz0;
                    dz_ext1 = dz0 + 1.0;
                } else {
                    zsv_ext0 = zsb + 1;
                    zsv_ext1 = zsb + 1;
                    dz_ext0 = dz0 - 1.0;
                    dz_ext1 = dz0 - 1.0;
                }
            } else {
                let c = a_point | b_point;
                if c & 0x01 == 0 {
                    xsv_ext0 = xsb;
                    xsv_ext1 = xsb - 1;
                    dx_ext0 = dx0 - 2.0 * SQUISH3;
                    dx_ext1 = dx0 + 1.0 - SQUISH3;
                } else {
                    xsv_ext0 = xsb + 1;
                    xsv_ext1 = xsb + 1;
                    dx_ext0 = dx0 - 1.0 - 2.0 * SQUISH3;
                    dx_ext1 = dx0 - 1.0 - SQUISH3;
                }
                if c & 0x02 == 0 {
                    ysv_ext0 = ysb;
                    ysv_ext1 = ysb - 1;
                    dy_ext0 = dy0 - 2.0 * SQUISH3;
                    dy_ext1 = dy0 + 1.0 - SQUISH3;
                } else {
                    ysv_ext0 = ysb + 1;
                    ysv_ext1 = ysb + 1;
                    dy_ext0 = dy0 - 1.0 - 2.0 * SQUISH3;
                    dy_ext1 = dy0 - 1.0 - SQUISH3;
                }
                if c & 0x04 == 0 {
                    zsv_ext0 = zsb;
                    zsv_ext1 = zsb - 1;
                    dz_ext0 = dz0 - 2.0 * SQUISH3;
                    dz_ext1 = dz0 + 1.0 - SQUISH3;
                } else {
                    zsv_ext0 = zsb + 1;
                    zsv_ext1 = zsb + 1;
                    dz_ext0 = dz0 - 1.0 - 2.0 * SQUISH3;
                    dz_ext1 = dz0 - 1.0 - SQUISH3;
                }
            }
            // (0,0,0)
            self.contrib(&mut value, xsb, ysb, zsb, dx0, dy0, dz0);
            // (1,0,0)
            let dx1 = dx0 - 1.0 - SQUISH3;
            let dy1 = dy0 - 0.0 - SQUISH3;
            let dz1 = dz0 - 0.0 - SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb, zsb, dx1, dy1, dz1);
            // (0,1,0)
            let dx2 = dx0 - 0.0 - SQUISH3;
            let dy2 = dy0 - 1.0 - SQUISH3;
            let dz2 = dz1;
            self.contrib(&mut value, xsb, ysb + 1, zsb, dx2, dy2, dz2);
            // (0,0,1)
            let dx3 = dx2;
            let dy3 = dy1;
            let dz3 = dz0 - 1.0 - SQUISH3;
            self.contrib(&mut value, xsb, ysb, zsb + 1, dx3, dy3, dz3);
        } else if in_sum >= 2.0 {
            // Inside the tetrahedron at (1,1,1).
            let mut a_point = 0x06;
            let mut a_score = xins;
            let mut b_point = 0x05;
            let mut b_score = yins;
            if a_score <= b_score && zins < b_score {
                b_score = zins;
                b_point = 0x03;
            } else if a_score > b_score && zins < a_score {
                a_score = zins;
                a_point = 0x03;
            }
            let wins = 3.0 - in_sum;
            if wins < a_score || wins < b_score {
                let c = if b_score < a_score { b_point } else { a_point };
                if c & 0x01 != 0 {
                    xsv_ext0 = xsb + 2;
                    xsv_ext1 = xsb + 1;
                    dx_ext0 = dx0 - 2.0 - 3.0 * SQUISH3;
                    dx_ext1 = dx0 - 1.0 - 3.0 * SQUISH3;
                } else {
                    xsv_ext0 = xsb;
                    xsv_ext1 = xsb;
                    dx_ext0 = dx0 - 3.0 * SQUISH3;
                    dx_ext1 = dx0 - 3.0 * SQUISH3;
                }
                if c & 0x02 != 0 {
                    let (mut y0, mut y1) = (ysb + 1, ysb + 1);
                    let base = dy0 - 1.0 - 3.0 * SQUISH3;
                    let (mut d0, mut d1) = (base, base);
                    if c & 0x01 != 0 {
                        y1 += 1;
                        d1 -= 1.0;
                    } else {
                        y0 += 1;
                        d0 -= 1.0;
                    }
                    ysv_ext0 = y0;
                    ysv_ext1 = y1;
                    dy_ext0 = d0;
                    dy_ext1 = d1;
                } else {
                    ysv_ext0 = ysb;
                    ysv_ext1 = ysb;
                    dy_ext0 = dy0 - 3.0 * SQUISH3;
                    dy_ext1 = dy0 - 3.0 * SQUISH3;
                }
                if c & 0x04 != 0 {
                    zsv_ext0 = zsb + 1;
                    zsv_ext1 = zsb + 2;
                    dz_ext0 = dz0 - 1.0 - 3.0 * SQUISH3;
                    dz_ext1 = dz0 - 2.0 - 3.0 * SQUISH3;
                } else {
                    zsv_ext0 = zsb;
                    zsv_ext1 = zsb;
                    dz_ext0 = dz0 - 3.0 * SQUISH3;
                    dz_ext1 = dz0 - 3.0 * SQUISH3;
                }
            } else {
                let c = a_point & b_point;
                if c & 0x01 != 0 {
                    xsv_ext0 = xsb + 1;
                    xsv_ext1 = xsb + 2;
                    dx_ext0 = dx0 - 1.0 - SQUISH3;
                    dx_ext1 = dx0 - 2.0 - 2.0 * SQUISH3;
                } else {
                    xsv_ext0 = xsb;
                    xsv_ext1 = xsb;
                    dx_ext0 = dx0 - SQUISH3;
                    dx_ext1 = dx0 - 2.0 * SQUISH3;
                }
                if c & 0x02 != 0 {
                    ysv_ext0 = ysb + 1;
                    ysv_ext1 = ysb + 2;
                    dy_ext0 = dy0 - 1.0 - SQUISH3;
                    dy_ext1 = dy0 - 2.0 - 2.0 * SQUISH3;
                } else {
                    ysv_ext0 = ysb;
                    ysv_ext1 = ysb;
                    dy_ext0 = dy0 - SQUISH3;
                    dy_ext1 = dy0 - 2.0 * SQUISH3;
                }
                if c & 0x04 != 0 {
                    zsv_ext0 = zsb + 1;
                    zsv_ext1 = zsb + 2;
                    dz_ext0 = dz0 - 1.0 - SQUISH3;
                    dz_ext1 = dz0 - 2.0 - 2.0 * SQUISH3;
                } else {
                    zsv_ext0 = zsb;
                    zsv_ext1 = zsb;
                    dz_ext0 = dz0 - SQUISH3;
                    dz_ext1 = dz0 - 2.0 * SQUISH3;
                }
            }
            // (1,1,0)
            let dx3 = dx0 - 1.0 - 2.0 * SQUISH3;
            let dy3 = dy0 - 1.0 - 2.0 * SQUISH3;
            let dz3 = dz0 - 0.0 - 2.0 * SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb + 1, zsb, dx3, dy3, dz3);
            // (1,0,1)
            let dx2 = dx3;
            let dy2 = dy0 - 0.0 - 2.0 * SQUISH3;
            let dz2 = dz0 - 1.0 - 2.0 * SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb, zsb + 1, dx2, dy2, dz2);
            // (0,1,1)
            let dx1 = dx0 - 0.0 - 2.0 * SQUISH3;
            let dy1 = dy3;
            let dz1 = dz2;
            self.contrib(&mut value, xsb, ysb + 1, zsb + 1, dx1, dy1, dz1);
            // (1,1,1)
            dx0 = dx0 - 1.0 - 3.0 * SQUISH3;
            dy0 = dy0 - 1.0 - 3.0 * SQUISH3;
            dz0 = dz0 - 1.0 - 3.0 * SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb + 1, zsb + 1, dx0, dy0, dz0);
        } else {
            // Inside the octahedron in between.
            let (a_score, mut a_point, mut a_further);
            let p1 = xins + yins;
            if p1 > 1.0 {
                a_score = p1 - 1.0;
                a_point = 0x03;
                a_further = true;
            } else {
                a_score = 1.0 - p1;
                a_point = 0x04;
                a_further = false;
            }
            let (b_score, mut b_point, mut b_further);
            let p2 = xins + zins;
            if p2 > 1.0 {
                b_score = p2 - 1.0;
                b_point = 0x05;
                b_further = true;
            } else {
                b_score = 1.0 - p2;
                b_point = 0x02;
                b_further = false;
            }
            let p3 = yins + zins;
            if p3 > 1.0 {
                let score = p3 - 1.0;
                if a_score <= b_score && a_score < score {
                    a_point = 0x06;
                    a_further = true;
                } else if a_score > b_score && b_score < score {
                    b_point = 0x06;
                    b_further = true;
                }
            } else {
                let score = 1.0 - p3;
                if a_score <= b_score && a_score < score {
                    a_point = 0x01;
                    a_further = false;
                } else if a_score > b_score && b_score < score {
                    b_point = 0x01;
                    b_further = false;
                }
            }
            if a_further == b_further {
                if a_further {
                    dx_ext0 = dx0 - 1.0 - 3.0 * SQUISH3;
                    dy_ext0 = dy0 - 1.0 - 3.0 * SQUISH3;
                    dz_ext0 = dz0 - 1.0 - 3.0 * SQUISH3;
                    xsv_ext0 = xsb + 1;
                    ysv_ext0 = ysb + 1;
                    zsv_ext0 = zsb + 1;
                    let c = a_point & b_point;
                    if c & 0x01 != 0 {
                        dx_ext1 = dx0 - 2.0 - 2.0 * SQUISH3;
                        dy_ext1 = dy0 - 2.0 * SQUISH3;
                        dz_ext1 = dz0 - 2.0 * SQUISH3;
                        xsv_ext1 = xsb + 2;
                        ysv_ext1 = ysb;
                        zsv_ext1 = zsb;
                    } else if c & 0x02 != 0 {
                        dx_ext1 = dx0 - 2.0 * SQUISH3;
                        dy_ext1 = dy0 - 2.0 - 2.0 * SQUISH3;
                        dz_ext1 = dz0 - 2.0 * SQUISH3;
                        xsv_ext1 = xsb;
                        ysv_ext1 = ysb + 2;
                        zsv_ext1 = zsb;
                    } else {
                        dx_ext1 = dx0 - 2.0 * SQUISH3;
                        dy_ext1 = dy0 - 2.0 * SQUISH3;
                        dz_ext1 = dz0 - 2.0 - 2.0 * SQUISH3;
                        xsv_ext1 = xsb;
                        ysv_ext1 = ysb;
                        zsv_ext1 = zsb + 2;
                    }
                } else {
                    dx_ext0 = dx0;
                    dy_ext0 = dy0;
                    dz_ext0 = dz0;
                    xsv_ext0 = xsb;
                    ysv_ext0 = ysb;
                    zsv_ext0 = zsb;
                    let c = a_point | b_point;
                    if c & 0x01 == 0 {
                        dx_ext1 = dx0 + 1.0 - SQUISH3;
                        dy_ext1 = dy0 - 1.0 - SQUISH3;
                        dz_ext1 = dz0 - 1.0 - SQUISH3;
                        xsv_ext1 = xsb - 1;
                        ysv_ext1 = ysb + 1;
                        zsv_ext1 = zsb + 1;
                    } else if c & 0x02 == 0 {
                        dx_ext1 = dx0 - 1.0 - SQUISH3;
                        dy_ext1 = dy0 + 1.0 - SQUISH3;
                        dz_ext1 = dz0 - 1.0 - SQUISH3;
                        xsv_ext1 = xsb + 1;
                        ysv_ext1 = ysb - 1;
                        zsv_ext1 = zsb + 1;
                    } else {
                        dx_ext1 = dx0 - 1.0 - SQUISH3;
                        dy_ext1 = dy0 - 1.0 - SQUISH3;
                        dz_ext1 = dz0 + 1.0 - SQUISH3;
                        xsv_ext1 = xsb + 1;
                        ysv_ext1 = ysb + 1;
                        zsv_ext1 = zsb - 1;
                    }
                }
            } else {
                let (c1, c2) = if a_further {
                    (a_point, b_point)
                } else {
                    (b_point, a_point)
                };
                if c1 & 0x01 == 0 {
                    dx_ext0 = dx0 + 1.0 - SQUISH3;
                    dy_ext0 = dy0 - 1.0 - SQUISH3;
                    dz_ext0 = dz0 - 1.0 - SQUISH3;
                    xsv_ext0 = xsb - 1;
                    ysv_ext0 = ysb + 1;
                    zsv_ext0 = zsb + 1;
                } else if c1 & 0x02 == 0 {
                    dx_ext0 = dx0 - 1.0 - SQUISH3;
                    dy_ext0 = dy0 + 1.0 - SQUISH3;
                    dz_ext0 = dz0 - 1.0 - SQUISH3;
                    xsv_ext0 = xsb + 1;
                    ysv_ext0 = ysb - 1;
                    zsv_ext0 = zsb + 1;
                } else {
                    dx_ext0 = dx0 - 1.0 - SQUISH3;
                    dy_ext0 = dy0 - 1.0 - SQUISH3;
                    dz_ext0 = dz0 + 1.0 - SQUISH3;
                    xsv_ext0 = xsb + 1;
                    ysv_ext0 = ysb + 1;
                    zsv_ext0 = zsb - 1;
                }
                let mut dxe = dx0 - 2.0 * SQUISH3;
                let mut dye = dy0 - 2.0 * SQUISH3;
                let mut dze = dz0 - 2.0 * SQUISH3;
                let (mut xe, mut ye, mut ze) = (xsb, ysb, zsb);
                if c2 & 0x01 != 0 {
                    dxe -= 2.0;
                    xe += 2;
                } else if c2 & 0x02 != 0 {
                    dye -= 2.0;
                    ye += 2;
                } else {
                    dze -= 2.0;
                    ze += 2;
                }
                dx_ext1 = dxe;
                dy_ext1 = dye;
                dz_ext1 = dze;
                xsv_ext1 = xe;
                ysv_ext1 = ye;
                zsv_ext1 = ze;
            }
            // (1,0,0)
            let dx1 = dx0 - 1.0 - SQUISH3;
            let dy1 = dy0 - 0.0 - SQUISH3;
            let dz1 = dz0 - 0.0 - SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb, zsb, dx1, dy1, dz1);
            // (0,1,0)
            let dx2 = dx0 - 0.0 - SQUISH3;
            let dy2 = dy0 - 1.0 - SQUISH3;
            let dz2 = dz1;
            self.contrib(&mut value, xsb, ysb + 1, zsb, dx2, dy2, dz2);
            // (0,0,1)
            let dx3 = dx2;
            let dy3 = dy1;
            let dz3 = dz0 - 1.0 - SQUISH3;
            self.contrib(&mut value, xsb, ysb, zsb + 1, dx3, dy3, dz3);
            // (1,1,0)
            let dx4 = dx0 - 1.0 - 2.0 * SQUISH3;
            let dy4 = dy0 - 1.0 - 2.0 * SQUISH3;
            let dz4 = dz0 - 0.0 - 2.0 * SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb + 1, zsb, dx4, dy4, dz4);
            // (1,0,1)
            let dx5 = dx4;
            let dy5 = dy0 - 0.0 - 2.0 * SQUISH3;
            let dz5 = dz0 - 1.0 - 2.0 * SQUISH3;
            self.contrib(&mut value, xsb + 1, ysb, zsb + 1, dx5, dy5, dz5);
            // (0,1,1)
            let dx6 = dx0 - 0.0 - 2.0 * SQUISH3;
            let dy6 = dy4;
            let dz6 = dz5;
            self.contrib(&mut value, xsb, ysb + 1, zsb + 1, dx6, dy6, dz6);
        }
        self.contrib(
            &mut value, xsv_ext0, ysv_ext0, zsv_ext0, dx_ext0, dy_ext0, dz_ext0,
        );
        self.contrib(
            &mut value, xsv_ext1, ysv_ext1, zsv_ext1, dx_ext1, dy_ext1, dz_ext1,
        );
        value / NORM3
    }
}

#[cfg(test)]
mod tests {
    use super::OpenSimplex;

    #[test]
    fn noise3_matches_the_python_package() {
        // spec crafter.md §2.2 (opensimplex 0.4.5.1).
        let n = OpenSimplex::new(0);
        assert_eq!(n.noise3(0.5, 1.5, 3.0), 0.06257990730752334);
        assert_eq!(n.noise3(-2.25, 7.5, 8.0), -0.015163974425896575);
        assert_eq!(n.noise3(0.0, 0.0, 0.0), 1.1984697154842467e-66);
        assert_eq!(
            OpenSimplex::new(1_234_567).noise3(1.0 / 3.0, 2.0 / 7.0, 6.0),
            -0.501596901845218
        );
        assert_eq!(
            OpenSimplex::new(487_388_145).noise3(10.0 / 15.0, 20.0 / 15.0, 3.0),
            -0.006974132228836679
        );
    }
}
