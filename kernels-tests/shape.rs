//! Reshape, permute, slice, split, concat, broadcast: exact copies, so tolerance 0.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops;

#[test]
fn permute_matches_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(50);
    for (s, perm) in [
        (vec![1], vec![0]),
        (vec![3, 17], vec![1, 0]),
        (vec![2, 3, 5], vec![2, 0, 1]),
        (vec![4, 1, 3, 257], vec![3, 1, 0, 2]),
        (vec![1024, 1025], vec![1, 0]),
    ] {
        let (x, xc) = param_pair(&g, &mut r, &s, -1.0, 1.0);
        let want = cpu::permute(&xc, &perm);
        assert_close(
            &format!("permute {s:?} {perm:?}"),
            &read(&ops::permute(&x, &perm).expect("p")),
            &want,
            0.0,
            0.0,
        );
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let mut inv = vec![0; perm.len()];
        for (d, &p) in perm.iter().enumerate() {
            inv[p] = d;
        }
        let got = gpu_grad(&g, &x, &w, |x| ops::permute(x, &perm).expect("p"));
        assert_close("permute grad", &got, &cpu::permute(&w, &inv), 0.0, 0.0);
    }
    let x = g.zeros(&[2, 3]).expect("x");
    assert!(ops::permute(&x, &[0, 0]).is_err());
}

#[test]
fn slice_split_and_concat_match_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(51);
    for (s, axis, start, len) in [
        (vec![5], 0, 1, 3),
        (vec![17, 3], 0, 16, 1),
        (vec![17, 3], 1, 1, 2),
        (vec![3, 257, 2], 1, 100, 157),
        (vec![1, 4, 5], 2, 0, 5),
    ] {
        let (x, xc) = param_pair(&g, &mut r, &s, -1.0, 1.0);
        let want = cpu::slice(&xc, axis, start, len);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let y = ops::slice(&x, axis, start, len).expect("slice");
        assert_close(
            &format!("slice {s:?} {axis} {start} {len}"),
            &read(&y),
            &want,
            0.0,
            0.0,
        );
        let got = gpu_grad(&g, &x, &w, |x| {
            ops::slice(x, axis, start, len).expect("slice")
        });
        assert_close(
            "slice grad",
            &got,
            &cpu::slice_backward(&s, axis, start, &w),
            0.0,
            0.0,
        );
    }
    for (shapes, axis) in [
        (vec![vec![1], vec![3]], 0),
        (vec![vec![17, 3], vec![17, 1], vec![17, 5]], 1),
        (vec![vec![2, 3, 4], vec![5, 3, 4]], 0),
        (vec![vec![2, 257, 3], vec![2, 1, 3]], 1),
    ] {
        let pairs: Vec<_> = shapes
            .iter()
            .map(|s| param_pair(&g, &mut r, s, -1.0, 1.0))
            .collect();
        let ts: Vec<&emerald_wgpu::Tensor> = pairs.iter().map(|p| &p.0).collect();
        let cs: Vec<&CpuTensor> = pairs.iter().map(|p| &p.1).collect();
        let want = cpu::concat(&cs, axis);
        let tape = g.tape().expect("tape");
        let y = ops::concat(&ts, axis).expect("concat");
        assert_close(&format!("concat {shapes:?}"), &read(&y), &want, 0.0, 0.0);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
            .expect("b");
        let mut start = 0;
        for (t, c) in &pairs {
            let want_g = cpu::slice(&w, axis, start, c.shape[axis]);
            assert_close(
                "concat grad",
                &read(&t.grad().expect("grad")),
                &want_g,
                0.0,
                0.0,
            );
            start += c.shape[axis];
        }
        // split undoes concat
        let sizes: Vec<usize> = shapes.iter().map(|s| s[axis]).collect();
        let parts = ops::split(&y, axis, &sizes).expect("split");
        for (p, c) in parts.iter().zip(&cs) {
            assert_close("split", &read(p), c, 0.0, 0.0);
        }
    }
    let x = g.zeros(&[4, 3]).expect("x");
    assert!(
        ops::slice(&x, 0, 3, 2)
            .unwrap_err()
            .to_string()
            .contains("outside axis 0")
    );
    assert!(
        ops::split(&x, 1, &[1, 1])
            .unwrap_err()
            .to_string()
            .contains("do not add up")
    );
    let y = g.zeros(&[4, 2]).expect("y");
    assert!(ops::concat(&[&x, &y], 0).is_err());
}

/// `concat` joins up to six parts a dispatch (shaders/concat.wgsl) and splits its gradient
/// the same way: 1, 3, 6, 7 and 13 parts (across the group boundary), empty parts, parts
/// that are views at offsets into one buffer, parts without a gradient among ones with, and
/// one large join. Exact copies: tolerance 0.
#[test]
fn concat_of_many_parts_matches_cpu_in_one_dispatch_per_six() {
    let Some(g) = gpu() else { return };
    let mut r = rng(53);
    for (count, inner, axis_len, outer, axis) in [
        (1, vec![3], 2, vec![], 0),
        (3, vec![], 1, vec![17], 1),
        (6, vec![5], 3, vec![2], 1),
        (7, vec![1], 1, vec![], 0),
        (13, vec![4], 2, vec![3, 2], 2),
        (2, vec![257], 33, vec![9], 1),
    ] {
        let shape_of = |i: usize| -> Vec<usize> {
            let mut s: Vec<usize> = outer.clone();
            // Every fourth part is empty along the axis; the others vary in length.
            s.push(if i % 4 == 3 { 0 } else { axis_len + i % 3 });
            s.extend(&inner);
            s
        };
        let shapes: Vec<Vec<usize>> = (0..count).map(shape_of).collect();
        let mut parts = Vec::new();
        for (i, s) in shapes.iter().enumerate() {
            // Parts 2 mod 5 are constants; parts 1 mod 5 are views past the start of a
            // parameter's buffer (a group's packed gradients and products look like this).
            let (t, c) = if i % 5 == 2 {
                pair(&g, &mut r, s, -1.0, 1.0)
            } else {
                param_pair(&g, &mut r, s, -1.0, 1.0)
            };
            parts.push((t, c));
        }
        let tape = g.tape().expect("tape");
        let holder = param_pair(
            &g,
            &mut r,
            &[7 + shapes[0].iter().product::<usize>()],
            -1.0,
            1.0,
        );
        let view = ops::slice(&holder.0, 0, 7, shapes[0].iter().product()).expect("view");
        let view = view.reshape(&shapes[0]).expect("view");
        let view_c = cpu::slice(&holder.1, 0, 7, shapes[0].iter().product());
        let view_c = CpuTensor::from_f32(&shapes[0], &view_c.to_f32());
        let mut ts: Vec<&emerald_wgpu::Tensor> = parts.iter().map(|p| &p.0).collect();
        let mut cs: Vec<&CpuTensor> = parts.iter().map(|p| &p.1).collect();
        ts.push(&view);
        cs.push(&view_c);
        let want = cpu::concat(&cs, axis);
        let what = format!("concat of {} parts {:?} along {axis}", ts.len(), want.shape);
        let d0 = g.exec_stats().dispatches;
        let y = ops::concat(&ts, axis).expect("concat");
        let dispatches = g.exec_stats().dispatches - d0;
        let nonempty = cs.iter().filter(|c| !c.data.is_empty()).count();
        assert_eq!(
            dispatches as usize,
            nonempty.div_ceil(6),
            "{what}: dispatches"
        );
        assert_close(&what, &read(&y), &want, 0.0, 0.0);
        let w = cpu_rand(&mut r, &want.shape, -1.0, 1.0);
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
            .expect("backward");
        let mut start = 0;
        for (i, c) in cs.iter().enumerate() {
            let want_g = cpu::slice(&w, axis, start, c.shape[axis]);
            start += c.shape[axis];
            if i == cs.len() - 1 {
                // The view's gradient lands in its holder's, past the first 7.
                let got = read(&holder.0.grad().expect("holder grad"));
                assert!(
                    got[..7].iter().all(|&v| v == 0.0),
                    "{what}: outside the view"
                );
                assert_close(&format!("{what}: view grad"), &got[7..], &want_g, 0.0, 0.0);
            } else if i % 5 == 2 {
                assert!(ts[i].grad().is_none(), "{what}: a constant got a gradient");
            } else {
                let got = read(&ts[i].grad().expect("grad"));
                assert_close(&format!("{what}: part {i} grad"), &got, &want_g, 0.0, 0.0);
            }
        }
    }
}

/// `accumulate_parts`: up to six gradients added into disjoint ranges of one buffer in one
/// dispatch (a parameter group's gradient views), against a plain loop; sizes 1, 3, 17,
/// 257, 4 099 and one over a million. Each element is one f32 addition, the same single
/// rounding as the reference's in f32: tolerance 0.
#[test]
fn accumulate_parts_adds_each_gradient_into_its_range() {
    use emerald_wgpu::engine::optim::{ParamGroup, ParamInit};
    let Some(g) = gpu() else { return };
    let mut r = rng(54);
    for sizes in [
        vec![1],
        vec![3, 17, 257],
        vec![1, 3, 17, 257, 4099, 5],
        vec![(1 << 20) + 3, 2],
    ] {
        let names: Vec<String> = (0..sizes.len()).map(|i| format!("p{i}")).collect();
        let shapes: Vec<[usize; 1]> = sizes.iter().map(|&n| [n]).collect();
        let inits = sizes
            .iter()
            .enumerate()
            .map(|(i, &n)| ParamInit {
                name: &names[i],
                shape: &shapes[i],
                values: vec![0.0; n],
            })
            .collect();
        let group = ParamGroup::new(&g, "acc", inits).expect("group");
        let accs: Vec<emerald_wgpu::Tensor> = group
            .params()
            .iter()
            .map(|p| p.grad().expect("a group's parameter has a gradient view"))
            .collect();
        // Start from a gradient already there: the sum adds to it.
        let mut want = Vec::new();
        let mut grads = Vec::new();
        for (acc, &n) in accs.iter().zip(&sizes) {
            let before = rand_vec(&mut r, n, -1.0, 1.0);
            let add = rand_vec(&mut r, n, -1.0, 1.0);
            let b = g.upload("before", &[n], &before).expect("b");
            ops::accumulate_parts(&[(acc, &b)]).expect("seed");
            want.push(
                before
                    .iter()
                    .zip(&add)
                    .map(|(x, y)| x + y)
                    .collect::<Vec<f32>>(),
            );
            grads.push(g.upload("g", &[n], &add).expect("g"));
        }
        let pairs: Vec<(&emerald_wgpu::Tensor, &emerald_wgpu::Tensor)> =
            accs.iter().zip(&grads).collect();
        let d0 = g.exec_stats().dispatches;
        ops::accumulate_parts(&pairs).expect("accumulate");
        assert_eq!(g.exec_stats().dispatches - d0, 1, "{sizes:?}: one dispatch");
        for (i, acc) in accs.iter().enumerate() {
            assert_eq!(read(acc), want[i], "{sizes:?}: part {i}");
        }
    }
    // Overlapping ranges, more than six and mismatched shapes are refused by name.
    let group = ParamGroup::new(
        &g,
        "refuse",
        vec![ParamInit {
            name: "w",
            shape: &[4],
            values: vec![0.0; 4],
        }],
    )
    .expect("group");
    let acc = group.params()[0].grad().expect("grad");
    let x = g.zeros(&[4]).expect("x");
    let e = ops::accumulate_parts(&[(&acc, &x), (&acc, &x)]).expect_err("overlap");
    assert!(e.to_string().contains("disjoint"), "{e}");
    let seven: Vec<_> = (0..7).map(|_| (&acc, &x)).collect();
    assert!(ops::accumulate_parts(&seven).is_err());
    let y = g.zeros(&[3]).expect("y");
    assert!(ops::accumulate_parts(&[(&acc, &y)]).is_err());
}

/// `write_slices`: several in-place slice writes, up to three a dispatch, against a plain
/// loop (the destination with the slice overwritten): 1, 3 and 5 writes (across a
/// dispatch's three), along the first, middle and last axis, one large, and a source that
/// lies in a destination's buffer. Exact copies: tolerance 0.
#[test]
fn write_slices_match_cpu_in_one_dispatch_per_three() {
    let Some(g) = gpu() else { return };
    let mut r = rng(55);
    // (dst shape, axis, start, len along the axis) per write.
    type Write = (Vec<usize>, usize, usize, usize);
    let cases: Vec<Vec<Write>> = vec![
        vec![(vec![3, 17], 1, 16, 1)],
        vec![
            (vec![4, 9, 8], 1, 3, 1),
            (vec![4, 9, 8], 1, 3, 1),
            (vec![4, 9], 1, 3, 1),
        ],
        vec![
            (vec![5], 0, 1, 3),
            (vec![2, 3, 257], 2, 100, 157),
            (vec![17, 3], 0, 0, 17),
            (vec![1, 4, 5], 2, 4, 1),
            (vec![64, 17, 512], 1, 16, 1),
        ],
    ];
    for writes in &cases {
        let mut dsts = Vec::new();
        let mut wants = Vec::new();
        let mut srcs = Vec::new();
        for (shape, axis, start, len) in writes {
            let (d, dc) = pair(&g, &mut r, shape, -1.0, 1.0);
            let mut ss = shape.clone();
            ss[*axis] = *len;
            let (src, sc) = pair(&g, &mut r, &ss, -1.0, 1.0);
            // The plain loop: every element of the source to its place in the destination.
            let mut want = dc.clone();
            let dst_strides: Vec<usize> = (0..shape.len())
                .map(|d| shape[d + 1..].iter().product())
                .collect();
            for i in 0..sc.data.len() {
                let mut rem = i;
                let mut off = 0;
                for d in (0..ss.len()).rev() {
                    let idx = rem % ss[d];
                    rem /= ss[d];
                    off += (idx + if d == *axis { *start } else { 0 }) * dst_strides[d];
                }
                want.data[off] = sc.data[i];
            }
            dsts.push(d);
            wants.push(want);
            srcs.push(src);
        }
        let list: Vec<_> = writes
            .iter()
            .enumerate()
            .map(|(i, (_, axis, start, _))| (&dsts[i], *axis, *start, &srcs[i]))
            .collect();
        let d0 = g.exec_stats().dispatches;
        ops::write_slices(&list).expect("write_slices");
        let what = format!("{} writes", writes.len());
        assert_eq!(
            (g.exec_stats().dispatches - d0) as usize,
            writes.len().div_ceil(ops::WRITE_PARTS),
            "{what}: dispatches"
        );
        for (i, (d, want)) in dsts.iter().zip(&wants).enumerate() {
            assert_close(
                &format!("{what}: destination {i}"),
                &read(d),
                want,
                0.0,
                0.0,
            );
        }
    }
    // A source in a destination's buffer (x written over itself, through a view of the same
    // buffer, beside a write of x into z) is copied first, not bound read-only and
    // read-write in one dispatch (wgpu would refuse it at the next sync).
    let (x, xc) = pair(&g, &mut r, &[3, 4], -1.0, 1.0);
    let same = x.reshape(&[3, 4]).expect("view of x's buffer");
    let (z, zc) = pair(&g, &mut r, &[6, 4], -1.0, 1.0);
    ops::write_slices(&[(&z, 0, 3, &same), (&x, 0, 0, &same)]).expect("write");
    let mut want_z = zc.clone();
    want_z.data[12..].copy_from_slice(&xc.data);
    assert_close("z rows 3.. = x", &read(&z), &want_z, 0.0, 0.0);
    assert_close("x unchanged", &read(&x), &xc, 0.0, 0.0);
    let y = g.zeros(&[2, 4]).expect("y");
    // Shapes that do not fit are refused by name.
    let bad = ops::write_slices(&[(&y, 0, 1, &x)]).expect_err("too long");
    assert!(bad.to_string().contains("does not fit"), "{bad}");
}

#[test]
fn reshape_is_a_view_with_gradient_and_checks_sizes() {
    let Some(g) = gpu() else { return };
    let mut r = rng(52);
    let (x, xc) = param_pair(&g, &mut r, &[3, 4], -1.0, 1.0);
    let y = x.reshape(&[2, 6]).expect("reshape");
    assert_eq!(read(&y), xc.to_f32());
    let w = cpu_rand(&mut r, &[2, 6], -1.0, 1.0);
    let got = gpu_grad(&g, &x, &w, |x| x.reshape(&[2, 6]).expect("r"));
    assert_eq!(got, w.to_f32());
    let e = x.reshape(&[5]).expect_err("size mismatch");
    assert!(e.to_string().contains("12 elements"), "{e}");
}

#[test]
fn broadcast_to_matches_cpu_and_sums_its_gradient_back() {
    let Some(g) = gpu() else { return };
    let mut r = rng(53);
    let (x, xc) = param_pair(&g, &mut r, &[3, 1], -1.0, 1.0);
    let zeros = CpuTensor::zeros(&[2, 3, 5]);
    let want = cpu::binary(&zeros, &xc, ops::BinaryOp::Add);
    let y = ops::broadcast_to(&x, &[2, 3, 5]).expect("b");
    assert_close("broadcast_to", &read(&y), &want, 0.0, 0.0);
    let w = cpu_rand(&mut r, &[2, 3, 5], -1.0, 1.0);
    let got = gpu_grad(&g, &x, &w, |x| ops::broadcast_to(x, &[2, 3, 5]).expect("b"));
    let (_, want_g) = cpu::binary_backward(&zeros, &xc, &w, ops::BinaryOp::Add);
    assert_close("broadcast_to grad", &got, &want_g, 1e-6, 1e-6);
}
