#include "comm/slab.hpp"

#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <string>

#include "comm/collective.hpp"
#include "comm/exchange.hpp"
#include "kernels/errors.hpp"

namespace granular::comm {

namespace {
constexpr int kTagToLeft = 11, kTagToRight = 12, kTagCount = 13;
}

Slab::Slab(MPI_Comm comm, int dim, double L, double cutoff, std::int64_t particles) : comm_(comm) {
  MPI_Comm_rank(comm, &rank_);
  MPI_Comm_size(comm, &size_);
  left_ = (rank_ - 1 + size_) % size_;
  right_ = (rank_ + 1) % size_;
  grid_ = make_grid(dim, L, cutoff, particles);
  if (grid_.nc[0] < 3)
    throw InputError("the box side L = " + std::to_string(L) + " holds fewer than 3 neighbour cells of side 2R + skin = " +
                     std::to_string(cutoff) + " (needs L >= " + std::to_string(3 * cutoff) +
                     "): use more particles, a lower system.volume_fraction, or a smaller neighbor.skin");
  if (size_ > grid_.nc[0])
    throw InputError(std::to_string(size_) + " ranks exceed the " + std::to_string(grid_.nc[0]) +
                     " slab layers this box has (L / (2R + skin)); run at most " + std::to_string(grid_.nc[0]) +
                     " ranks and use more OpenMP threads per rank");
  std::vector<int> ls(size_ + 1);
  for (int r = 0; r <= size_; ++r) ls[r] = static_cast<int>(static_cast<long>(grid_.nc[0]) * r / size_);
  set_layer_start(ls);
}

void Slab::set_layer_start(const std::vector<int>& ls) {
  if (ls != layer_start_) edges_known_ = false;
  layer_start_ = ls;
  grid_.cx0 = ls[rank_];
  grid_.nl = ls[rank_ + 1] - ls[rank_];
  layer_owner_.assign(static_cast<std::size_t>(grid_.nc[0]), 0);
  for (int r = 0; r < size_; ++r)
    for (int l = ls[r]; l < ls[r + 1]; ++l) layer_owner_[static_cast<std::size_t>(l)] = r;
}

int Slab::owner_of_x(double x) const { return layer_owner_[static_cast<std::size_t>(grid_.global_layer(x))]; }

bool Slab::rebalance(const Particles& p, double threshold, double* before, double* after,
                     const std::uint32_t* weight) {
  const int nc = grid_.nc[0];
  std::vector<long long> mine(nc, 0), all(nc, 0);
  for (std::size_t i = 0; i < p.nlocal; ++i) mine[grid_.global_layer(p.x[0][i])] += weight ? weight[i] : 1;
  check_mpi(MPI_Allreduce(mine.data(), all.data(), nc, MPI_LONG_LONG, MPI_SUM, comm_), "rebalance");
  long long total = 0;
  for (long long c : all) total += c;
  auto imbalance = [&](const std::vector<int>& ls) {
    long long worst = 0;
    for (int r = 0; r < size_; ++r) {
      long long n = 0;
      for (int l = ls[r]; l < ls[r + 1]; ++l) n += all[l];
      worst = std::max(worst, n);
    }
    return total > 0 ? static_cast<double>(worst) * size_ / static_cast<double>(total) : 1.0;
  };
  const double now = imbalance(layer_start_);
  if (before) *before = now;
  if (after) *after = now;
  if (size_ == 1 || total == 0 || now <= threshold) return false;
  // greedy prefix split: rank r ends where the prefix first reaches (r + 1) / P of the particles, keeping at least
  // one layer for each rank still to come
  std::vector<int> ls(size_ + 1, 0);
  ls[size_] = nc;
  long long prefix = 0;
  int l = 0;
  for (int r = 0; r < size_ - 1; ++r) {
    const long long target = total * (r + 1) / size_;
    int end = std::max(l + 1, ls[r] + 1);
    prefix += all[end - 1];
    while (end < nc - (size_ - 1 - r) && prefix + all[end] <= target) prefix += all[end++];
    // take the next layer too when that lands closer to the target
    if (end < nc - (size_ - 1 - r) && target - prefix > prefix + all[end] - target) prefix += all[end++];
    ls[r + 1] = end;
    l = end;
  }
  const double better = imbalance(ls);
  if (!(better < now)) return false;
  set_layer_start(ls);
  if (after) *after = better;
  return true;
}

void Slab::migrate(Particles& p, double moved) {
  const int d = p.dim;
  const std::size_t rl = record_len(d);
  p.nghost = 0;
  if (size_ == 1) return;  // every particle is this rank's
  const bool edges = edges_known_ && moved < grid_.w[0] && send_left_end_ <= send_right_begin_ &&
                     send_right_begin_ <= p.nlocal;
  edges_known_ = false;  // until build_ghosts finds the layers again
  // the leavers (ascending) and their owners: from the two send ranges when only those can have left, else all
  std::vector<int> scount(size_, 0), rcount(size_, 0);
  std::vector<std::size_t> out;
  std::vector<int> dest;
  auto scan = [&](std::size_t b, std::size_t e) {
    for (std::size_t i = b; i < e; ++i) {
      const int o = owner_of_x(p.x[0][i]);
      if (o != rank_) {
        out.push_back(i);
        dest.push_back(o);
        scount[o] += static_cast<int>(rl);
      }
    }
  };
  if (edges) {
    scan(0, send_left_end_);
    scan(send_right_begin_, p.nlocal);
  } else {
    scan(0, p.nlocal);
  }
  check_mpi(MPI_Alltoall(scount.data(), 1, MPI_INT, rcount.data(), 1, MPI_INT, comm_), "migrate counts");
  std::vector<int> sdisp(size_, 0), rdisp(size_, 0);
  for (int r = 1; r < size_; ++r) {
    sdisp[r] = sdisp[r - 1] + scount[r - 1];
    rdisp[r] = rdisp[r - 1] + rcount[r - 1];
  }
  mig_send_.resize(out.size() * rl);
  mig_recv_.resize(static_cast<std::size_t>(rdisp[size_ - 1] + rcount[size_ - 1]));
  std::vector<int> fill(sdisp);
  for (std::size_t q = 0; q < out.size(); ++q) {
    pack_record(p, out[q], &mig_send_[fill[dest[q]]]);
    fill[dest[q]] += static_cast<int>(rl);
  }
  // fill the holes with the last particles that stay (leavers at the end just shorten the array); the order of the
  // owned particles does not matter, the cell sort follows
  std::size_t lo = 0, hi = out.size(), tail = p.nlocal;
  while (lo < hi) {
    if (out[hi - 1] == tail - 1) {
      --hi;
      --tail;
      continue;
    }
    const std::size_t from = tail - 1, to = out[lo++];
    --tail;
    p.id[to] = p.id[from];
    for (int k = 0; k < d; ++k) {
      p.x[k][to] = p.x[k][from];
      p.v[k][to] = p.v[k][from];
      p.a[k][to] = p.a[k][from];
    }
  }
  const std::size_t keep = tail;
  check_mpi(MPI_Alltoallv(mig_send_.data(), scount.data(), sdisp.data(), MPI_DOUBLE, mig_recv_.data(),
                          rcount.data(), rdisp.data(), MPI_DOUBLE, comm_),
            "migrate");
  const std::size_t nin = mig_recv_.size() / rl;
  p.reserve_total(keep + nin);
  for (std::size_t q = 0; q < nin; ++q) unpack_record(p, keep + q, &mig_recv_[q * rl]);
  p.nlocal = keep + nin;
  counters_.migrated += out.size();
  counters_.migrate_bytes += out.size() * rl * sizeof(double);
}

void Slab::pack(const Particles& p, std::size_t b, std::size_t e, bool with_v, bool with_id,
                std::vector<double>& buf) {
  const int d = p.dim;
  const std::size_t rl = (with_id ? 1 : 0) + static_cast<std::size_t>(d) * (with_v ? 2 : 1);
  buf.resize((e - b) * rl);
  double* out = buf.data();
  for (std::size_t i = b; i < e; ++i) {
    if (with_id) std::memcpy(out++, &p.id[i], sizeof(double));
    for (int k = 0; k < d; ++k) *out++ = p.x[k][i];
    if (with_v)
      for (int k = 0; k < d; ++k) *out++ = p.v[k][i];
  }
}

namespace {
void unpack(Particles& p, std::size_t at, std::size_t n, bool with_v, bool with_id, const std::vector<double>& buf) {
  const int d = p.dim;
  const double* in = buf.data();
  for (std::size_t q = 0; q < n; ++q) {
    const std::size_t i = at + q;
    if (with_id) std::memcpy(&p.id[i], in++, sizeof(double));
    for (int k = 0; k < d; ++k) p.x[k][i] = *in++;
    if (with_v)
      for (int k = 0; k < d; ++k) p.v[k][i] = *in++;
  }
}
}  // namespace

void Slab::build_ghosts(Particles& p, bool with_v) {
  const int x0 = grid_.cx0, xl = grid_.cx0 + grid_.nl - 1;
  // owned particles are sorted by layer: first layer is a prefix, last layer a suffix
  std::size_t e1 = 0;
  while (e1 < p.nlocal && grid_.global_layer(p.x[0][e1]) == x0) ++e1;
  std::size_t bl = p.nlocal;
  while (bl > 0 && grid_.global_layer(p.x[0][bl - 1]) == xl) --bl;
  send_left_end_ = e1;
  send_right_begin_ = bl;
  send_right_n_ = p.nlocal - bl;
  edges_known_ = true;
  ordered_ = false;
  if (size_ == 1) {  // my own neighbour: the ghosts are copies of my last layer (left) and first (right), no MPI
    const std::size_t n = p.nlocal;
    n_left_ = n - bl;
    n_right_ = e1;
    p.reserve_total(n + n_left_ + n_right_);
    auto copy = [&](auto& arr) {
      std::copy(arr.begin() + static_cast<std::ptrdiff_t>(bl), arr.begin() + static_cast<std::ptrdiff_t>(n),
                arr.begin() + static_cast<std::ptrdiff_t>(n));
      std::copy(arr.begin(), arr.begin() + static_cast<std::ptrdiff_t>(e1),
                arr.begin() + static_cast<std::ptrdiff_t>(n + n_left_));
    };
    copy(p.id);
    for (int k = 0; k < p.dim; ++k) {
      copy(p.x[k]);
      if (with_v) copy(p.v[k]);
    }
    p.nghost = n_left_ + n_right_;
    return;
  }
  long to_left = static_cast<long>(e1), to_right = static_cast<long>(p.nlocal - bl), from_left = 0, from_right = 0;
  check_mpi(MPI_Sendrecv(&to_left, 1, MPI_LONG, left_, kTagCount, &from_right, 1, MPI_LONG, right_, kTagCount, comm_,
                         MPI_STATUS_IGNORE),
            "ghost counts");
  check_mpi(MPI_Sendrecv(&to_right, 1, MPI_LONG, right_, kTagCount + 1, &from_left, 1, MPI_LONG, left_,
                         kTagCount + 1, comm_, MPI_STATUS_IGNORE),
            "ghost counts");
  n_left_ = static_cast<std::size_t>(from_left);
  n_right_ = static_cast<std::size_t>(from_right);
  const std::size_t rl = 1 + static_cast<std::size_t>(p.dim) * (with_v ? 2 : 1);
  pack(p, 0, e1, with_v, true, sbuf_l_);
  pack(p, bl, p.nlocal, with_v, true, sbuf_r_);
  rbuf_l_.resize(n_left_ * rl);
  rbuf_r_.resize(n_right_ * rl);
  check_mpi(MPI_Sendrecv(sbuf_l_.data(), static_cast<int>(sbuf_l_.size()), MPI_DOUBLE, left_, kTagToLeft,
                         rbuf_r_.data(), static_cast<int>(rbuf_r_.size()), MPI_DOUBLE, right_, kTagToLeft, comm_,
                         MPI_STATUS_IGNORE),
            "ghost exchange");
  check_mpi(MPI_Sendrecv(sbuf_r_.data(), static_cast<int>(sbuf_r_.size()), MPI_DOUBLE, right_, kTagToRight,
                         rbuf_l_.data(), static_cast<int>(rbuf_l_.size()), MPI_DOUBLE, left_, kTagToRight, comm_,
                         MPI_STATUS_IGNORE),
            "ghost exchange");
  p.reserve_total(p.nlocal + n_left_ + n_right_);
  unpack(p, p.nlocal, n_left_, with_v, true, rbuf_l_);
  unpack(p, p.nlocal + n_left_, n_right_, with_v, true, rbuf_r_);
  p.nghost = n_left_ + n_right_;
  counters_.ghost_messages += 2;
  counters_.ghost_bytes += (sbuf_l_.size() + sbuf_r_.size()) * sizeof(double);
}

// The refresh's four non-blocking messages, the receive buffers sized by the caller.
void Slab::post_update() {
  check_mpi(MPI_Irecv(rbuf_l_.data(), static_cast<int>(rbuf_l_.size()), MPI_DOUBLE, left_, kTagToRight, comm_, &req_[0]),
            "ghost update");
  check_mpi(MPI_Irecv(rbuf_r_.data(), static_cast<int>(rbuf_r_.size()), MPI_DOUBLE, right_, kTagToLeft, comm_, &req_[1]),
            "ghost update");
  check_mpi(MPI_Isend(sbuf_l_.data(), static_cast<int>(sbuf_l_.size()), MPI_DOUBLE, left_, kTagToLeft, comm_, &req_[2]),
            "ghost update");
  check_mpi(MPI_Isend(sbuf_r_.data(), static_cast<int>(sbuf_r_.size()), MPI_DOUBLE, right_, kTagToRight, comm_, &req_[3]),
            "ghost update");
  in_flight_ = true;
  counters_.ghost_messages += 2;
  counters_.ghost_bytes += (sbuf_l_.size() + sbuf_r_.size()) * sizeof(double);
}

void Slab::begin_update(const Particles& p, bool with_v) {
  const std::size_t rl = static_cast<std::size_t>(p.dim) * (with_v ? 2 : 1);
  upd_with_v_ = with_v;
  pack(p, 0, send_left_end_, with_v, false, sbuf_l_);
  pack(p, send_right_begin_, p.nlocal, with_v, false, sbuf_r_);
  rbuf_l_.resize(n_left_ * rl);
  rbuf_r_.resize(n_right_ * rl);
  post_update();
}

void Slab::end_update(Particles& p) {
  if (!in_flight_) return;
  check_mpi(MPI_Waitall(4, req_, MPI_STATUSES_IGNORE), "ghost update wait");
  in_flight_ = false;
  if (!ordered_) {
    unpack(p, p.nlocal, n_left_, upd_with_v_, false, rbuf_l_);
    unpack(p, p.nlocal + n_left_, n_right_, upd_with_v_, false, rbuf_r_);
    return;
  }
  const int d = p.dim;
  auto scatter = [&](const std::vector<double>& buf, const std::vector<std::uint32_t>& ro, std::size_t n,
                     std::size_t base) {
    const double* in = buf.data();
    for (std::size_t q = 0; q < n; ++q) {
      const std::size_t i = base + ro[q];
      for (int k = 0; k < d; ++k) p.x[k][i] = *in++;
      if (upd_with_v_)
        for (int k = 0; k < d; ++k) p.v[k][i] = *in++;
    }
  };
  scatter(rbuf_l_, ro_l_, upd_n_l_, p.nlocal);
  scatter(rbuf_r_, ro_r_, upd_n_r_, p.nlocal + n_left_);
}

void Slab::set_refresh_order(std::vector<std::uint32_t> left_order, std::vector<std::uint32_t> left_starts,
                             std::vector<std::uint32_t> right_order, std::vector<std::uint32_t> right_starts) {
  if (left_order.size() != send_left_end_ || right_order.size() != send_right_n_ ||
      left_starts.size() != right_starts.size())
    throw std::logic_error("Slab::set_refresh_order: the orders do not match the send ranges");
  if (size_ == 1) throw std::logic_error("Slab::set_refresh_order: one rank has nothing to refresh");
  so_l_ = std::move(left_order);
  ss_l_ = std::move(left_starts);
  so_r_ = std::move(right_order);
  ss_r_ = std::move(right_starts);
  // what I send to the left, my left neighbour receives as its right ghosts, and the other way round
  ro_l_.resize(n_left_);
  ro_r_.resize(n_right_);
  rs_l_.resize(ss_l_.size());
  rs_r_.resize(ss_l_.size());
  const int ns = static_cast<int>(ss_l_.size());
  check_mpi(MPI_Sendrecv(so_l_.data(), static_cast<int>(so_l_.size()), MPI_UINT32_T, left_, kTagToLeft, ro_r_.data(),
                         static_cast<int>(ro_r_.size()), MPI_UINT32_T, right_, kTagToLeft, comm_, MPI_STATUS_IGNORE),
            "refresh order");
  check_mpi(MPI_Sendrecv(so_r_.data(), static_cast<int>(so_r_.size()), MPI_UINT32_T, right_, kTagToRight,
                         ro_l_.data(), static_cast<int>(ro_l_.size()), MPI_UINT32_T, left_, kTagToRight, comm_,
                         MPI_STATUS_IGNORE),
            "refresh order");
  check_mpi(MPI_Sendrecv(ss_l_.data(), ns, MPI_UINT32_T, left_, kTagCount, rs_r_.data(), ns, MPI_UINT32_T, right_,
                         kTagCount, comm_, MPI_STATUS_IGNORE),
            "refresh order");
  check_mpi(MPI_Sendrecv(ss_r_.data(), ns, MPI_UINT32_T, right_, kTagCount + 1, rs_l_.data(), ns, MPI_UINT32_T, left_,
                         kTagCount + 1, comm_, MPI_STATUS_IGNORE),
            "refresh order");
  ordered_ = true;
}

void Slab::begin_update(Particles& p, bool with_v, int level) {
  if (!ordered_) {
    begin_update(p, with_v);
    return;
  }
  if (size_ == 1) throw std::logic_error("Slab::begin_update: one rank has no refresh order (its lists name no ghost)");
  gather_refresh(p, with_v, level, 0);
  gather_refresh(p, with_v, level, 1);
  post_refresh(p.dim, with_v, level);
}

void Slab::gather_refresh(const Particles& p, bool with_v, int level, int side) {
  if (!refresh_gathers()) throw std::logic_error("Slab::gather_refresh: only several ranks with a refresh order pack");
  const int d = p.dim;
  const auto lv = static_cast<std::size_t>(level);
  const std::size_t rl = static_cast<std::size_t>(d) * (with_v ? 2 : 1);
  std::vector<double>& buf = side == 0 ? sbuf_l_ : sbuf_r_;
  const std::vector<std::uint32_t>& so = side == 0 ? so_l_ : so_r_;
  const std::size_t n = side == 0 ? ss_l_[lv] : ss_r_[lv];
  const std::size_t base = side == 0 ? 0 : send_right_begin_;
  buf.resize(n * rl);
  double* out = buf.data();
  for (std::size_t q = 0; q < n; ++q) {
    const std::size_t i = base + so[q];
    for (int k = 0; k < d; ++k) *out++ = p.x[k][i];
    if (with_v)
      for (int k = 0; k < d; ++k) *out++ = p.v[k][i];
  }
}

void Slab::post_refresh(int d, bool with_v, int level) {
  const auto lv = static_cast<std::size_t>(level);
  const std::size_t rl = static_cast<std::size_t>(d) * (with_v ? 2 : 1);
  upd_with_v_ = with_v;
  upd_n_l_ = rs_l_[lv];
  upd_n_r_ = rs_r_[lv];
  rbuf_l_.resize(upd_n_l_ * rl);
  rbuf_r_.resize(upd_n_r_ * rl);
  post_update();
}

}  // namespace granular::comm
