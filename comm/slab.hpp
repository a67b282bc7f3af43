// Slab decomposition along x: each rank owns a run of cell layers; ghosts are the neighbours' boundary layers.
//
// Send lists are index ranges: after the cell sort, a rank's first layer is [0, send_left_end) and its last
// layer is [send_right_begin, nlocal), built once per rebuild and reused every step until the next. A ghost refresh
// packs those ranges, or (set_refresh_order) only their particles of the levels asked for, in an order both sides
// agreed at the rebuild: the engine refreshes only the awake particles. The refresh is non-blocking (begin_update / end_update) so the force on
// interior particles is computed while it is in flight. With one rank both neighbours are this rank itself and
// the same code runs, except that build_ghosts copies the rank's own first and last layers without MPI (and
// migrate returns at once: nothing can leave).
#pragma once
#include <mpi.h>

#include <cmath>
#include <vector>

#include "kernels/cells.hpp"
#include "kernels/particles.hpp"

namespace granular::comm {

struct CommCounters {
  std::uint64_t ghost_messages = 0, ghost_bytes = 0, migrated = 0, migrate_bytes = 0;
};

class Slab {
 public:
  // Cells of side >= cutoff; layers split evenly over the ranks. Throws InputError when the box holds fewer than 3
  // cells per side or fewer x-layers than ranks (with the limit in the message).
  Slab(MPI_Comm comm, int dim, double L, double cutoff, std::int64_t particles = 0);

  const CellGrid& grid() const { return grid_; }
  int rank() const { return rank_; }
  int size() const { return size_; }
  const std::vector<int>& layer_start() const { return layer_start_; }
  int owner_of_x(double x) const;
  double x_lo() const { return grid_.cx0 * grid_.w[0]; }
  double x_hi() const { return (grid_.cx0 + grid_.nl) * grid_.w[0]; }
  // Moves the slab boundaries (load balancing); takes effect at the next migrate().
  void set_layer_start(const std::vector<int>& ls);

  // Load balance (collective): from the particles per global layer (an exact integer reduction), the layer
  // boundaries that split the particles most evenly (prefix sums; every rank keeps at least one layer). Applies
  // them and returns true when the current max/avg of the ranks' counts exceeds threshold and the new split is
  // better; the caller then migrates. The decision is integer arithmetic on global counts: every rank agrees, and
  // the physics does not see it (the state's bits do not depend on the decomposition).
  // weight (optional, per owned particle): its load; without it every particle counts 1
  bool rebalance(const Particles& p, double threshold, double* imbalance_before, double* imbalance_after,
                 const std::uint32_t* weight = nullptr);

  // Sends owned particles outside this rank's layers to their owners (general: any distance). With moved (a bound
  // on every owned particle's x displacement since the last build_ghosts) below the layer width, and the slab
  // boundaries unchanged since then, only the particles that were in the first or last owned layer can have left:
  // only the two send ranges are scanned. The owned particles' order changes either way (the cell sort follows).
  void migrate(Particles& p, double moved = INFINITY);
  // After the owned particles are sorted by cell: exchanges the boundary layers (id, x and, when asked, v) and
  // appends them as ghosts: layer 0 first (n_left_ghosts of them), then layer nl + 1.
  void build_ghosts(Particles& p, bool with_velocity);
  std::size_t n_left_ghosts() const { return n_left_; }
  std::size_t send_left_end() const { return send_left_end_; }
  std::size_t send_right_begin() const { return send_right_begin_; }

  // Ghost refresh between rebuilds: same particles, same order, new coordinates (and velocities).
  void begin_update(const Particles& p, bool with_velocity);
  void end_update(Particles& p);

  // Optional, after build_ghosts (collective with the neighbours): the send ranges' particles grouped by a level
  // (the engine's wake bucket), as positions inside each range (left_order for [0, send_left_end), right_order
  // for [send_right_begin, nlocal)) with where each level begins (starts, nlevels + 1 entries). The neighbours
  // learn the receiving side. From then until the next build_ghosts, begin_update(p, v, level) refreshes only the
  // particles of levels [0, level): the others' ghost copies keep the values they had (the engine's sleeping
  // particles, which nobody reads closer than 2R). Several ranks only: one rank's lists name the ghosts' own
  // particles (ghost_source), so it has nothing to refresh.
  void set_refresh_order(std::vector<std::uint32_t> left_order, std::vector<std::uint32_t> left_starts,
                         std::vector<std::uint32_t> right_order, std::vector<std::uint32_t> right_starts);
  void begin_update(Particles& p, bool with_velocity, int level);
  bool in_flight() const { return in_flight_; }
  // One rank, after build_ghosts: the owned particle whose copy ghost g (nlocal <= g < nlocal + nghost) is (the left
  // ghosts copy the last layer, the right ones the first).
  std::size_t ghost_source(std::size_t g, std::size_t nlocal) const {
    return g < nlocal + n_left_ ? send_right_begin_ + (g - nlocal) : g - nlocal - n_left_;
  }
  // Several ranks with a refresh order: begin_update(p, v, level) in two steps, so that threads can share the
  // first: gather_refresh packs one side's send buffer (side 0 the left, 1 the right; the two touch disjoint
  // buffers), then post_refresh (with the same level, once both sides are packed; the thread that calls MPI) posts
  // the messages. end_update completes them as usual.
  bool refresh_gathers() const { return size_ > 1 && ordered_; }
  void gather_refresh(const Particles& p, bool with_velocity, int level, int side);
  void post_refresh(int dim, bool with_velocity, int level);

  const CommCounters& counters() const { return counters_; }

 private:
  void pack(const Particles& p, std::size_t b, std::size_t e, bool with_v, bool with_id, std::vector<double>& buf);
  void post_update();
  MPI_Comm comm_;
  int rank_ = 0, size_ = 1, left_ = 0, right_ = 0;
  CellGrid grid_;
  std::vector<int> layer_start_;  // size + 1 global layer boundaries
  std::vector<int> layer_owner_;  // per global layer, its rank
  std::size_t n_left_ = 0, n_right_ = 0, send_left_end_ = 0, send_right_begin_ = 0, send_right_n_ = 0;
  bool edges_known_ = false;  // the send ranges hold the first and last owned layers of the current slab
  std::vector<double> sbuf_l_, sbuf_r_, rbuf_l_, rbuf_r_;
  MPI_Request req_[4];
  // refresh by level (set_refresh_order): what this rank sends (positions in its send ranges) and receives
  // (positions in its ghost blocks), each with the starts of the levels
  bool ordered_ = false;
  std::vector<std::uint32_t> so_l_, ss_l_, so_r_, ss_r_, ro_l_, rs_l_, ro_r_, rs_r_;
  std::size_t upd_n_l_ = 0, upd_n_r_ = 0;  // ghosts received by the refresh in flight (ordered)
  bool in_flight_ = false, upd_with_v_ = false;
  std::vector<double> mig_send_, mig_recv_;
  CommCounters counters_;
};

}  // namespace granular::comm
