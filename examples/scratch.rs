use emerald_wgpu::Gpu;
fn main() {
    let g = Gpu::from_arg(None).unwrap();
    println!("{:?}", g.adapter_info());
    for n in [1usize<<12, 1<<14, 1<<16, 1<<18, 1<<20] {
        let v: Vec<f32> = (0..n).map(|i| ((i % 7) as f32) * 0.25).collect();
        let x = g.upload("x", &[n], &v).unwrap();
        let s = x.sum(0, false).unwrap().to_vec().unwrap();
        let back = x.to_vec().unwrap();
        let ok = back == v;
        println!("n={n} gpu={} cpu={} roundtrip_ok={ok}", s[0], v.iter().map(|&x| x as f64).sum::<f64>());
    }
}
