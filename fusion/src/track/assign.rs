//! Minimum-cost assignment (the Hungarian method, in the shortest-augmenting-path form with
//! potentials, O(n²m)) over a dense cost matrix: the tracker's track–measurement association
//! and the identity score's global matching of ids.

/// The column assigned to each row of `cost` (rows × columns, every row the same length,
/// costs finite) so that the sum of the assigned costs is least; every row gets a column when
/// there are at least as many columns as rows, else every column gets a row and the rows
/// left over get `None`.
pub fn min_cost_assignment(cost: &[Vec<f64>]) -> Vec<Option<usize>> {
    let n = cost.len();
    let m = cost.first().map_or(0, Vec::len);
    if n == 0 || m == 0 {
        return vec![None; n];
    }
    if n > m {
        // solve the transpose: every column gets a row
        let t: Vec<Vec<f64>> = (0..m)
            .map(|j| {
                (0..n)
                    .map(|i| cost[i].get(j).copied().unwrap_or(0.0))
                    .collect()
            })
            .collect();
        let cols = min_cost_assignment(&t);
        let mut rows = vec![None; n];
        for (j, i) in cols.into_iter().enumerate() {
            if let Some(i) = i {
                rows[i] = Some(j);
            }
        }
        return rows;
    }
    let at = |i: usize, j: usize| cost[i].get(j).copied().unwrap_or(0.0);
    // 1-based rows and columns; column 0 is the virtual start of each augmenting path
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut row_of = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0usize;
        let mut min_v = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            for j in 1..=m {
                if used[j] {
                    continue;
                }
                let cur = at(i0 - 1, j - 1) - u[i0] - v[j];
                if cur < min_v[j] {
                    min_v[j] = cur;
                    way[j] = j0;
                }
                if min_v[j] < delta {
                    delta = min_v[j];
                    j1 = j;
                }
            }
            if j1 == 0 {
                // only non-finite costs left: stop rather than loop
                break;
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_v[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        // augment along the path back to the virtual column
        while j0 != 0 {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
        }
    }
    let mut out = vec![None; n];
    for j in 1..=m {
        if row_of[j] > 0 {
            out[row_of[j] - 1] = Some(j - 1);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(cost: &[Vec<f64>], a: &[Option<usize>]) -> f64 {
        a.iter()
            .enumerate()
            .filter_map(|(i, j)| j.map(|j| cost[i][j]))
            .sum()
    }

    /// Every assignment of rows to distinct columns, by brute force.
    fn best(cost: &[Vec<f64>]) -> f64 {
        fn go(cost: &[Vec<f64>], i: usize, used: &mut Vec<bool>, acc: f64, best: &mut f64) {
            if i == cost.len() {
                *best = best.min(acc);
                return;
            }
            let free = used.iter().filter(|u| !**u).count();
            if free < cost.len() - i {
                // more rows than columns: row i may stay unassigned
                go(cost, i + 1, used, acc, best);
            }
            for j in 0..used.len() {
                if !used[j] {
                    used[j] = true;
                    go(cost, i + 1, used, acc + cost[i][j], best);
                    used[j] = false;
                }
            }
        }
        let mut b = f64::INFINITY;
        go(cost, 0, &mut vec![false; cost[0].len()], 0.0, &mut b);
        b
    }

    #[test]
    fn the_greedy_choice_is_not_the_least_total() {
        // greedy takes (0,0) = 1 and leaves (1,1) = 10; the optimum is 2 + 3
        let c = vec![vec![1.0, 2.0], vec![3.0, 10.0]];
        assert_eq!(min_cost_assignment(&c), vec![Some(1), Some(0)]);
    }

    #[test]
    fn rectangular_matrices_match_brute_force() {
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) % 100) as f64 / 7.0 - 3.0
        };
        for (n, m) in [(1, 1), (2, 3), (3, 2), (4, 4), (5, 3), (3, 6), (6, 6)] {
            for _ in 0..20 {
                let c: Vec<Vec<f64>> = (0..n).map(|_| (0..m).map(|_| next()).collect()).collect();
                let a = min_cost_assignment(&c);
                let cols: Vec<usize> = a.iter().flatten().copied().collect();
                let mut dedup = cols.clone();
                dedup.sort_unstable();
                dedup.dedup();
                assert_eq!(dedup.len(), cols.len(), "a column twice: {a:?}");
                assert_eq!(cols.len(), n.min(m));
                assert!((total(&c, &a) - best(&c)).abs() < 1e-9, "{c:?} {a:?}");
            }
        }
        assert!(min_cost_assignment(&[]).is_empty());
        assert_eq!(min_cost_assignment(&[vec![]]), vec![None]);
    }
}
