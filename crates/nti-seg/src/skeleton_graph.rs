//! The skeleton of one component as a sparse 8-connected graph
//! (`SkeletonGraph`, used by step 4's analysis): pixel kinds, branch walks
//! for spur pruning, groups, and the longest geodesic path
//! ([`ordered_path`]).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

const SQRT_2: f64 = std::f64::consts::SQRT_2;

/// What a skeleton pixel is to its 8 neighbours (see [`SkeletonGraph::kind`]).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum PixelKind {
    /// An end point.
    End,
    /// A junction pixel.
    Junction,
    /// A pixel of a curve.
    Curve,
}

const NONE: u32 = u32::MAX;

/// A skeleton as a sparse graph: node `i` is pixel `pts[i]` (raster
/// order), `nbr[i][k]` its neighbour in direction `k` (or `NONE`), the
/// directions clockwise from north: N, NE, E, SE, S, SW, W, NW (even `k`
/// are the orthogonal ones).
/// Pruning clears `alive`. Memory grows with the skeleton, not its
/// bounding box.
pub(crate) struct SkeletonGraph {
    pub(crate) pts: Vec<(u32, u32)>,
    nbr: Vec<[u32; 8]>,
    pub(crate) alive: Vec<bool>,
}

impl SkeletonGraph {
    /// `pixels` must be sorted by `(y, x)` without duplicates.
    ///
    /// Neighbours come from a merge of each row with the rows above and
    /// below (all in raster order), so building the graph is linear in the
    /// number of pixels.
    pub(crate) fn new(pixels: &[(u32, u32)]) -> Self {
        let pts = pixels.to_vec();
        let n = pts.len();
        let mut nbr = vec![[NONE; 8]; n];
        // (y, first, end) of each row of pixels.
        let mut rows: Vec<(u32, usize, usize)> = Vec::new();
        for (i, &(_, y)) in pts.iter().enumerate() {
            match rows.last_mut() {
                Some(r) if r.0 == y => r.2 = i + 1,
                _ => rows.push((y, i, i + 1)),
            }
        }
        for (ri, &(y, s, e)) in rows.iter().enumerate() {
            let up = ri.checked_sub(1).map(|k| rows[k]).filter(|r| r.0 + 1 == y);
            let down = rows.get(ri + 1).copied().filter(|r| r.0 == y + 1);
            let mut cursor_up = up.map_or(0, |r| r.1);
            let mut cursor_down = down.map_or(0, |r| r.1);
            for i in s..e {
                let x = pts[i].0;
                if i > s && pts[i - 1].0 + 1 == x {
                    nbr[i][6] = (i - 1) as u32;
                }
                if i + 1 < e && pts[i + 1].0 == x + 1 {
                    nbr[i][2] = (i + 1) as u32;
                }
                // Directions for dx = -1, 0, 1 in the row above and below.
                for (row, cursor, dirs) in [
                    (up, &mut cursor_up, [7usize, 0, 1]),
                    (down, &mut cursor_down, [5usize, 4, 3]),
                ] {
                    let Some((_, _, end)) = row else {
                        continue;
                    };
                    while *cursor < end && pts[*cursor].0 + 1 < x {
                        *cursor += 1;
                    }
                    let mut k = *cursor;
                    while k < end && pts[k].0 <= x + 1 {
                        nbr[i][dirs[(pts[k].0 + 1 - x) as usize]] = k as u32;
                        k += 1;
                    }
                }
            }
        }
        let alive = vec![true; n];
        Self { pts, nbr, alive }
    }

    pub(crate) fn neighbour(&self, i: usize, k: usize) -> Option<usize> {
        let j = self.nbr[i][k];
        (j != NONE && self.alive[j as usize]).then_some(j as usize)
    }

    pub(crate) fn live(&self) -> Vec<usize> {
        (0..self.pts.len()).filter(|&i| self.alive[i]).collect()
    }

    /// Classifies a live pixel: an end (crossing number 1, i.e. one 0→1
    /// transition around the 8-neighbourhood, and fewer than 4
    /// neighbours), a junction (crossing number ≥ 3, or ≥ 4 neighbours:
    /// the pixels of a thick crossing, which a simple curve never has) or a
    /// curve pixel (crossing number 2, also at staircase corners).
    pub(crate) fn kind(&self, i: usize) -> PixelKind {
        let n: [bool; 8] = std::array::from_fn(|k| self.neighbour(i, k).is_some());
        let neighbours = n.iter().filter(|&&b| b).count();
        let crossings = (0..8).filter(|&k| !n[k] && n[(k + 1) % 8]).count();
        match crossings {
            1 if neighbours < 4 => PixelKind::End,
            c if c >= 3 || neighbours >= 4 => PixelKind::Junction,
            _ => PixelKind::Curve,
        }
    }

    fn adjacent8(&self, a: usize, b: usize) -> bool {
        let (pa, pb) = (self.pts[a], self.pts[b]);
        pa.0.abs_diff(pb.0) <= 1 && pa.1.abs_diff(pb.1) <= 1
    }

    fn step_length(&self, a: usize, b: usize) -> f64 {
        let (pa, pb) = (self.pts[a], self.pts[b]);
        if pa.0 != pb.0 && pa.1 != pb.1 {
            SQRT_2
        } else {
            1.0
        }
    }

    /// Length of a walked chain, skipping a pixel whose predecessor and
    /// successor already touch (the redundant corner of a staircase).
    fn chain_length(&self, chain: &[usize]) -> f64 {
        let mut kept: Vec<usize> = Vec::with_capacity(chain.len());
        for (k, &p) in chain.iter().enumerate() {
            let redundant = k > 0
                && k + 1 < chain.len()
                && kept
                    .last()
                    .is_some_and(|&q| self.adjacent8(q, chain[k + 1]));
            if !redundant {
                kept.push(p);
            }
        }
        kept.windows(2).map(|w| self.step_length(w[0], w[1])).sum()
    }

    /// Walks from end `start` along non-junction pixels. Returns the chain
    /// (without the junction), whether it stopped at a junction, and its
    /// length including the step onto the junction.
    pub(crate) fn walk_branch(
        &self,
        is_junction: &[bool],
        start: usize,
        visited: &mut [bool],
    ) -> (Vec<usize>, bool, f64) {
        let mut chain = vec![start];
        visited[start] = true;
        let mut cur = start;
        let result = loop {
            let mut junction_at = None;
            let mut next = None;
            // Orthogonal neighbours first, so that staircase corners are
            // walked through rather than left behind.
            for k in [0usize, 2, 4, 6, 1, 3, 5, 7] {
                let Some(q) = self.neighbour(cur, k) else {
                    continue;
                };
                if visited[q] {
                    continue;
                }
                if is_junction[q] {
                    junction_at.get_or_insert(q);
                } else if next.is_none() {
                    next = Some(q);
                }
            }
            if let Some(j) = junction_at {
                let mut with_junction = chain.clone();
                with_junction.push(j);
                break (true, self.chain_length(&with_junction));
            }
            match next {
                Some(q) => {
                    visited[q] = true;
                    chain.push(q);
                    cur = q;
                }
                None => break (false, self.chain_length(&chain)),
            }
        };
        for &p in &chain {
            visited[p] = false;
        }
        (chain, result.0, result.1)
    }

    /// Number of 8-connected groups among live nodes satisfying `member`.
    pub(crate) fn count_groups(&self, member: impl Fn(usize) -> bool) -> usize {
        let mut seen = vec![false; self.pts.len()];
        let mut groups = 0;
        let mut stack = Vec::new();
        for s in 0..self.pts.len() {
            if !self.alive[s] || seen[s] || !member(s) {
                continue;
            }
            groups += 1;
            seen[s] = true;
            stack.push(s);
            while let Some(u) = stack.pop() {
                for k in 0..8 {
                    if let Some(v) = self.neighbour(u, k) {
                        if !seen[v] && member(v) {
                            seen[v] = true;
                            stack.push(v);
                        }
                    }
                }
            }
        }
        groups
    }

    /// Dijkstra from node `src` with step costs 1 (orthogonal) and √2
    /// (diagonal) over live nodes. Returns the farthest node (ties: first
    /// in raster order), its distance and the predecessor table.
    fn dijkstra(&self, src: usize) -> (usize, f64, Vec<u32>) {
        let n = self.pts.len();
        let mut dist = vec![f64::INFINITY; n];
        let mut prev = vec![NONE; n];
        let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
        dist[src] = 0.0;
        heap.push(Reverse((0f64.to_bits(), src as u32)));
        while let Some(Reverse((dbits, u))) = heap.pop() {
            let u = u as usize;
            let d = f64::from_bits(dbits);
            if d > dist[u] {
                continue;
            }
            for k in 0..8 {
                let Some(v) = self.neighbour(u, k) else {
                    continue;
                };
                let nd = d + if k % 2 == 1 { SQRT_2 } else { 1.0 };
                if nd < dist[v] {
                    dist[v] = nd;
                    prev[v] = u as u32;
                    // Non-negative floats order like their bit patterns.
                    heap.push(Reverse((nd.to_bits(), v as u32)));
                }
            }
        }
        let mut far = src;
        for i in 0..n {
            if dist[i].is_finite() && dist[i] > dist[far] {
                far = i;
            }
        }
        (far, dist[far], prev)
    }

    /// The longest shortest path by a double Dijkstra sweep over live nodes.
    pub(crate) fn longest_path(&self) -> (Vec<(u32, u32)>, f64) {
        let live = self.live();
        let Some(&first) = live.first() else {
            return (Vec::new(), 0.0);
        };
        let start = live
            .iter()
            .copied()
            .find(|&i| self.kind(i) == PixelKind::End)
            .unwrap_or(first);
        let (a, _, _) = self.dijkstra(start);
        let (b, len, prev) = self.dijkstra(a);
        let mut path = vec![self.pts[b]];
        let mut cur = b;
        while cur != a {
            cur = prev[cur] as usize;
            path.push(self.pts[cur]);
        }
        let (p0, p1) = (path[0], path[path.len() - 1]);
        if (p1.1, p1.0) < (p0.1, p0.0) {
            path.reverse();
        }
        (path, len)
    }
}

/// The ordered path through an 8-connected set of pixels: the longest
/// shortest path found by a double sweep of Dijkstra's algorithm (from the
/// first end point, or the first pixel when there is none, to the farthest
/// pixel, then from there to the farthest again), with step costs 1 and √2.
/// On a simple curve this is the curve from one end to the other; on a tree
/// it is the longest end-to-end path. Returns the path, `(x, y)`, starting at
/// its end with the smaller `(y, x)`, and its length.
pub fn ordered_path(pixels: &[(u32, u32)]) -> (Vec<(u32, u32)>, f64) {
    let mut sorted = pixels.to_vec();
    sorted.sort_by_key(|&(x, y)| (y, x));
    sorted.dedup();
    SkeletonGraph::new(&sorted).longest_path()
}
