use super::{pair_errors, Kind, Tensor, OBJECTIVE_STATES};

#[test]
fn the_pair_errors_are_the_mean_over_pairs_in_any_number_of_passes() {
    let (_vs, pi) = crate::learn::seeded_net(3, 2, &Default::default(), 5).unwrap();
    let opts = (Kind::Float, tch::Device::Cpu);
    let _guard = tch::no_grad_guard();
    tch::manual_seed(1);
    let (m, k) = (7, 4);
    let fresh = Tensor::randn(&[m, k, 3], opts);
    let act = Tensor::randn(&[m, 2], opts);
    let one_pass = pair_errors(&pi, &fresh, &act, OBJECTIVE_STATES);
    // Two rows (8 states) per pass: four passes, the last one row.
    let passes = pair_errors(&pi, &fresh, &act, 8);
    assert!(passes.allclose(&one_pass, 1e-6, 1e-6, false));
    // Per row, the mean over ordered pairs i != j of p_i . p_j, less 2 a . mean p, plus |a|^2.
    let p = pi.forward(&fresh.view([m * k, 3])).view([m, k, 2]);
    for r in 0..m {
        let (pr, a) = (p.get(r), act.get(r));
        let mut pairs = 0.0;
        for i in 0..k {
            for j in (0..k).filter(|&j| j != i) {
                pairs += pr.get(i).dot(&pr.get(j)).double_value(&[]);
            }
        }
        let want = pairs / (k * (k - 1)) as f64
            - 2.0
                * a.dot(&pr.mean_dim(Some(&[0i64][..]), false, Kind::Float))
                    .double_value(&[])
            + a.dot(&a).double_value(&[]);
        let got = one_pass.double_value(&[r]);
        assert!(
            (got - want).abs() < 1e-5 * (1.0 + want.abs()),
            "row {r}: {got} vs {want}"
        );
    }
}
