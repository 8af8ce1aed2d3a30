//! Small dense kernels on row-major slices.
//!
//! These are the building blocks of the Kalman kernels: hand-written loops in
//! "axpy" form (the innermost loop runs over a contiguous row), so that the
//! compiler vectorises them, with no allocation. Matrices are row-major
//! `&[f64]` with explicit dimensions; every function documents which
//! triangle it reads. They are public so that other engines can reuse them,
//! but they assume correct slice lengths (checked with `debug_assert!`).

/// Cholesky factorisation `a = l lᵀ` of an `n × n` symmetric matrix, reading
/// only the lower triangle of `a`, writing the lower factor into `l` (the
/// strict upper triangle of `l` is set to zero).
///
/// Returns `Err(pivot)` with the 0-based index of the first pivot that is not
/// strictly positive (or not finite).
#[inline(always)]
pub fn cholesky_slice(a: &[f64], n: usize, l: &mut [f64]) -> Result<(), usize> {
    debug_assert!(a.len() >= n * n && l.len() >= n * n);
    for j in 0..n {
        // diagonal
        let mut s = a[j * n + j];
        {
            let lj = &l[j * n..j * n + j];
            for &v in lj {
                s -= v * v;
            }
        }
        if s.is_nan() || s <= 0.0 || !s.is_finite() {
            return Err(j);
        }
        let d = s.sqrt();
        l[j * n + j] = d;
        for k in j + 1..n {
            l[j * n + k] = 0.0;
        }
        let inv = 1.0 / d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            let (head, tail) = l.split_at_mut(i * n);
            let lj = &head[j * n..j * n + j];
            let li = &tail[..j];
            for k in 0..j {
                s -= li[k] * lj[k];
            }
            tail[j] = s * inv;
        }
    }
    Ok(())
}

/// In-place Cholesky that tolerates zero pivots: a "square root" `l` with
/// `l lᵀ = a` for a positive semi-definite `a` (exact when the null space is
/// spanned by coordinate axes, e.g. `blkdiag(Q, 0)`). A pivot below
/// `tol · max_k a_kk` is treated as zero and its column is zeroed.
/// Returns `Err(pivot)` if a pivot is clearly negative.
pub fn psd_factor_slice(a: &[f64], n: usize, l: &mut [f64], tol: f64) -> Result<(), usize> {
    let scale = (0..n).map(|k| a[k * n + k].abs()).fold(0.0_f64, f64::max);
    let thr = tol * scale;
    for v in l[..n * n].iter_mut() {
        *v = 0.0;
    }
    for j in 0..n {
        let mut s = a[j * n + j];
        for k in 0..j {
            s -= l[j * n + k] * l[j * n + k];
        }
        if s < -thr.max(f64::MIN_POSITIVE) * 10.0 || !s.is_finite() {
            return Err(j);
        }
        if s <= thr {
            continue; // zero column
        }
        let d = s.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = s / d;
        }
    }
    Ok(())
}

/// Solve `l x = b` in place for `b` of shape `n × ncols` (row-major), `l`
/// lower triangular `n × n`.
#[inline(always)]
pub fn solve_lower_slice(l: &[f64], n: usize, b: &mut [f64], ncols: usize) {
    for i in 0..n {
        let (done, rest) = b.split_at_mut(i * ncols);
        let bi = &mut rest[..ncols];
        let li = &l[i * n..i * n + i];
        for (k, &lik) in li.iter().enumerate() {
            let bk = &done[k * ncols..(k + 1) * ncols];
            for c in 0..ncols {
                bi[c] -= lik * bk[c];
            }
        }
        let inv = 1.0 / l[i * n + i];
        for v in bi.iter_mut() {
            *v *= inv;
        }
    }
}

/// Solve `lᵀ x = b` in place for `b` of shape `n × ncols` (row-major), `l`
/// lower triangular `n × n`.
#[inline(always)]
pub fn solve_lower_t_slice(l: &[f64], n: usize, b: &mut [f64], ncols: usize) {
    for i in (0..n).rev() {
        let (head, rest) = b.split_at_mut((i + 1) * ncols);
        let bi = &mut head[i * ncols..];
        for k in i + 1..n {
            let lki = l[k * n + i];
            let bk = &rest[(k - i - 1) * ncols..(k - i) * ncols];
            for c in 0..ncols {
                bi[c] -= lki * bk[c];
            }
        }
        let inv = 1.0 / l[i * n + i];
        for v in bi.iter_mut() {
            *v *= inv;
        }
    }
}

/// `c = a b` with `a: r × k`, `b: k × cc`, `c: r × cc` (overwritten).
#[inline(always)]
pub fn matmul_slice(a: &[f64], b: &[f64], c: &mut [f64], r: usize, k: usize, cc: usize) {
    for i in 0..r {
        let ci = &mut c[i * cc..(i + 1) * cc];
        for v in ci.iter_mut() {
            *v = 0.0;
        }
        let ai = &a[i * k..(i + 1) * k];
        for (l, &ail) in ai.iter().enumerate() {
            let bl = &b[l * cc..(l + 1) * cc];
            for j in 0..cc {
                ci[j] += ail * bl[j];
            }
        }
    }
}

/// `c = aᵀ b` with `a: k × r`, `b: k × cc`, `c: r × cc` (overwritten).
#[inline(always)]
pub fn matmul_tn_slice(a: &[f64], b: &[f64], c: &mut [f64], k: usize, r: usize, cc: usize) {
    for v in c[..r * cc].iter_mut() {
        *v = 0.0;
    }
    for l in 0..k {
        let al = &a[l * r..(l + 1) * r];
        let bl = &b[l * cc..(l + 1) * cc];
        for i in 0..r {
            let ali = al[i];
            let ci = &mut c[i * cc..(i + 1) * cc];
            for j in 0..cc {
                ci[j] += ali * bl[j];
            }
        }
    }
}

/// `out = aᵀ` for `a: r × c`.
#[inline(always)]
pub fn transpose_slice(a: &[f64], r: usize, c: usize, out: &mut [f64]) {
    for i in 0..r {
        for j in 0..c {
            out[j * r + i] = a[i * c + j];
        }
    }
}

/// Replace the `n × n` matrix `a` by `(a + aᵀ) / 2`.
#[inline(always)]
pub fn symmetrise_slice(a: &mut [f64], n: usize) {
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (a[i * n + j] + a[j * n + i]);
            a[i * n + j] = v;
            a[j * n + i] = v;
        }
    }
}

/// `y = a x` for `a: r × c`.
#[inline(always)]
pub fn matvec_slice(a: &[f64], x: &[f64], y: &mut [f64], r: usize, c: usize) {
    for i in 0..r {
        let ai = &a[i * c..(i + 1) * c];
        let mut s = 0.0;
        for j in 0..c {
            s += ai[j] * x[j];
        }
        y[i] = s;
    }
}

/// `out += w · a bᵀ` for `a: r`, `b: c`, `out: r × c`.
#[inline(always)]
pub fn add_outer_slice(out: &mut [f64], w: f64, a: &[f64], b: &[f64]) {
    let nb = b.len();
    for (i, &ai) in a.iter().enumerate() {
        let f = w * ai;
        let row = &mut out[i * nb..(i + 1) * nb];
        for j in 0..nb {
            row[j] += f * b[j];
        }
    }
}
