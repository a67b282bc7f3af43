#include "app/scene.hpp"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <toml++/toml.h>

#include "io/initial_state.hpp"
#include "kernels/errors.hpp"

namespace granular {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kInf = HUGE_VAL;

enum class T { Int, Float, Bool, String, FloatArray };

struct Key {
  const char* name;
  T type;
  const char* def;  // default, as a TOML value
  double lo, hi;    // numeric range
  bool lo_open, hi_open;
  const char* choices;  // "a|b" for strings
  const char* help;
  bool physics;
};

// The schema: every key a scene can use. Ranges are checked for every value, from a file or --set.
const std::vector<Key>& schema() {
  static const std::vector<Key> k = {
      {"system.dimension", T::Int, "3", 2, 3, false, false, "", "2 or 3", true},
      {"system.particles", T::Int, "32768", 1, 1e12, false, false, "", "number of particles N", true},
      {"system.volume_fraction", T::Float, "0.074", 0, 0.9069, true, true, "",
       "alpha = N (4/3) pi R^3 / L^3 (area fraction N pi R^2 / L^2 in 2D); sets L", true},
      {"system.box", T::Float, "0", 0, kInf, false, true, "", "box side L; 0 derives it from volume_fraction", true},
      {"system.radius", T::Float, "1.0", 0, kInf, true, true, "", "particle radius R", true},
      {"system.mass", T::Float, "1.0", 0, kInf, true, true, "", "particle mass m", true},
      {"contact.stiffness", T::Float, "1e5", 0, kInf, true, true, "", "Y", true},
      {"contact.normal_damping", T::Float, "102.0", 0, kInf, false, true, "", "gamma", true},
      {"contact.tangential_damping", T::Float, "51.0", 0, kInf, false, true, "", "gamma_s", true},
      {"contact.restitution", T::Float, "-1.0", -1, 1, false, false, "",
       "effective restitution r in (0, 1]; when given, gamma follows exactly (-1: use the dampings)", true},
      {"contact.tangential_ratio", T::Float, "0.5", 0, kInf, false, true, "",
       "gamma_s / gamma when contact.restitution is given", true},
      {"contact.convention", T::String, "'paper'", 0, 0, false, false, "paper|literal",
       "how Y and gamma enter the pair force (docs/PHYSICS.md)", true},
      {"contact.damping", T::String, "'trapezoidal'", 0, 0, false, false, "half_step|trapezoidal",
       "dashpot trapezoidal (second order in dt; default: 10x smaller restitution error at the same cost) or at the "
       "half-step velocity (first order, as LAMMPS)", true},
      {"contact.clamp", T::Bool, "false", 0, 0, false, false, "", "clamp the normal force at zero (not the paper's model)",
       true},
      {"initial.perturbation", T::Float, "0.1", 0, 1, false, true, "", "lattice jitter, fraction of the spacing", true},
      {"initial.velocity_variance", T::Float, "4.0", 0, kInf, false, true, "", "sigma: variance per component", true},
      {"initial.seed", T::Int, "20261213", 0, 9.2e18, false, false, "", "seed of the counter-based RNG", true},
      {"initial.from", T::String, "''", 0, 0, false, false, "",
       "start from this file's particles instead of the lattice (path from the working directory; '': the lattice): "
       "HDF5 with /particles/position, /particles/velocity (N x d), optional /particles/id, root attribute box "
       "(a granular checkpoint is one), or a LAMMPS data file (atom_style sphere, Atoms and Velocities sections). N "
       "and L come from the file; system.particles, system.box or system.volume_fraction given as well must agree",
       true},
      {"run.dt", T::Float, "4e-4", 0, kInf, true, true, "", "time step", true},
      {"run.t_end", T::Float, "6.0", 0, kInf, true, true, "", "end time", false},
      {"run.steps", T::Int, "0", 0, 9.2e18, false, false, "", "number of steps (overrides t_end when > 0)", false},
      {"neighbor.skin", T::Float, "0.6", 0, kInf, true, true, "", "Verlet skin (length)", false},
      {"neighbor.adapt_steps", T::Int, "400", 0, 1e6, false, false, "",
       "the list skin follows the gas: each rebuild sets it to 2 n times the longest step now, within [0.02 R, "
       "neighbor.skin], so that the lists last about n steps (0: always neighbor.skin; the cells and the halo are cut "
       "for neighbor.skin either way; the same results with any n)",
       false},
      {"neighbor.free_flight", T::Bool, "true", 0, 0, false, false, "",
       "skip the list entries whose two particles, flying straight since the rebuild (no contact yet), cannot touch "
       "before a step found at the rebuild (false: only the displacement bound skips entries; same results, slower)",
       false},
      {"tasks.block", T::Int, "65536", 16, 1e9, false, false, "",
       "particles per block: the owned particles are cut into blocks of consecutive cells of about this many (at "
       "least one per thread), and each step runs one task per block for the drift, the force and the kick",
       false},
      {"tasks.order_seed", T::Int, "0", 0, 9.2e18, false, false, "",
       "0: each step's tasks are created in block order; otherwise in an order shuffled per step from this seed "
       "(the results are the same: a check of the task graph)",
       false},
      {"analysis.enabled", T::Bool, "true", 0, 0, false, false, "", "measure anything beyond E(t)", false},
      {"analysis.samples", T::Int, "48", 2, 1e6, false, false, "", "number of analysis times", false},
      {"analysis.spacing", T::String, "'log'", 0, 0, false, false, "log|linear", "analysis times log- or linearly spaced",
       false},
      {"analysis.t_first", T::Float, "0.05", 0, kInf, true, true, "", "first log-spaced analysis time", false},
      {"analysis.grid", T::Int, "32", 2, 1024, false, false, "", "g: density on g^d sub-boxes", false},
      {"analysis.density", T::String, "'count'", 0, 0, false, false, "count|cic", "particle counts or cloud-in-cell",
       false},
      {"analysis.pdf", T::Bool, "true", 0, 0, false, false, "", "density PDF", false},
      {"analysis.pdf_bins", T::Int, "60", 2, 1e5, false, false, "", "PDF bins", false},
      {"analysis.spectrum", T::Bool, "true", 0, 0, false, false, "", "density power spectrum (FFTW-MPI)", false},
      {"analysis.fractal", T::Bool, "true", 0, 0, false, false, "", "box-counting dimension", false},
      {"analysis.fractal_grid", T::Int, "0", 0, 1024, false, false, "",
       "g_f: the box counting's own g_f^d grid (0: round((N/8)^(1/d)), about 8 particles per cell: 50^3 for the "
       "paper's 1e6 particles, its Fig. 2 resolution); analysis.grid stays the PDF's and the spectrum's", false},
      {"analysis.fractal_thresholds", T::FloatArray, "[1.0, 3.5]", 0, kInf, true, true, "",
       "thresholds c of {rho >= c rho_m}", false},
      {"analysis.fields", T::Bool, "true", 0, 0, false, false, "", "write fields.h5", false},
      {"analysis.snapshot", T::Bool, "true", 0, 0, false, false, "", "particle snapshot of 1/64 of the box at the end",
       false},
      {"analysis.fit_start", T::Float, "-1.0", -1, kInf, false, true, "", "start of the energy-fit window (-1: auto)",
       false},
      {"analysis.growth_start", T::Float, "-1.0", -1, kInf, false, true, "",
       "start of the growth fits' window (drho2, lambda, E_k; -1: each from where it left its noise floor)", false},
      {"analysis.fit_end", T::Float, "-1.0", -1, kInf, false, true, "", "end of the energy-fit window (-1: t_end)",
       false},
      {"analysis.restitution_phases", T::Int, "16", 1, 4096, false, false, "",
       "contact-onset phases of the restitution calibration", false},
      {"output.dir", T::String, "'out'", 0, 0, false, false, "", "output folder", false},
      {"output.progress", T::Float, "10.0", 0, kInf, true, true, "", "seconds between progress lines (not a terminal)",
       false},
      {"output.checkpoint_every", T::Float, "0.0", 0, kInf, false, true, "", "checkpoint cadence in simulated time (0: off)",
       false},
      {"output.checkpoint_steps", T::Int, "0", 0, 9.2e18, false, false, "", "checkpoint cadence in steps (0: off)", false},
      {"output.checkpoint_wall", T::Float, "0.0", 0, kInf, false, true, "", "checkpoint cadence in wall seconds (0: off)",
       false},
      {"output.keep", T::Int, "2", 1, 1e6, false, false, "", "checkpoints kept", false},
      {"output.walltime", T::Float, "0.0", 0, kInf, false, true, "",
       "wall-clock budget in seconds: checkpoint and stop before it runs out (0: none)", false},
      {"output.checkpoint_at_end", T::Bool, "true", 0, 0, false, false, "", "checkpoint at the end of the run", false},
      {"balance.enabled", T::Bool, "true", 0, 0, false, false, "",
       "move slab boundaries when the ranks' loads drift apart", false},
      {"balance.by", T::String, "'time'", 0, 0, false, false, "particles|work|time",
       "the load of a slab: its particles, or its work (1 + list entries per particle: what the force loop and the "
       "rebuild cost; clusters make it uneven where the particle counts are not), or its work times the rank's "
       "measured compute seconds per unit of work (cores of unequal speed; a rank's threads share its work through "
       "the task graph)", false},
      {"balance.threshold", T::Float, "1.1", 1, kInf, false, true, "",
       "rebalance when max/avg of the ranks' loads exceeds this", false},
      {"balance.every", T::Int, "10", 1, 1e9, false, false, "", "check the balance every this many neighbour rebuilds",
       false},
      {"stability.max_overlap", T::Float, "0.2", 0, 2, true, false, "", "stop (exit 3) when an overlap exceeds this times R",
       false},
      {"stability.check_energy", T::Bool, "true", 0, 0, false, false, "",
       "stop (exit 3) when the energy of a dissipative gas rises", false},
  };
  return k;
}

const Key* find_key(const std::string& name) {
  for (const auto& k : schema())
    if (name == k.name) return &k;
  return nullptr;
}

const char* type_name(T t) {
  switch (t) {
    case T::Int: return "an integer";
    case T::Float: return "a number";
    case T::Bool: return "true or false";
    case T::String: return "a string";
    case T::FloatArray: return "an array of numbers";
  }
  return "?";
}

// Shortest of 15-17 significant digits that reads back as the same double (exact in the resolved scene, short
// in messages).
std::string fmt_num(double x) {
  for (int prec = 15; prec <= 17; ++prec) {
    std::ostringstream o;
    o.precision(prec);
    o << x;
    if (prec == 17 || std::strtod(o.str().c_str(), nullptr) == x) return o.str();
  }
  return "";
}

// A value echoed in a message, cut to a readable length.
std::string clip(const std::string& s) { return s.size() <= 60 ? s : s.substr(0, 60) + "..."; }

[[noreturn]] void fail(const std::string& src, const std::string& key, const std::string& rule) {
  throw InputError(src + ": " + key + " " + rule);
}

void check_range(const std::string& src, const Key& k, double x) {
  if (!std::isfinite(x)) fail(src, k.name, "must be finite, got " + fmt_num(x));
  const bool below = k.lo_open ? !(x > k.lo) : !(x >= k.lo);
  const bool above = k.hi_open ? !(x < k.hi) : !(x <= k.hi);
  if (below || above) {
    std::string range = std::string(k.lo_open ? "(" : "[") + fmt_num(k.lo) + ", " +
                        (k.hi == kInf ? std::string("inf") : fmt_num(k.hi)) + (k.hi_open ? ")" : "]");
    fail(src, k.name, "must be in " + range + ", got " + fmt_num(x));
  }
}

struct Value {
  T type = T::Int;
  std::int64_t i = 0;
  double f = 0;
  bool b = false;
  std::string s;
  std::vector<double> arr;
};

// Converts and checks one TOML node for key k; src names where it came from.
Value convert(const std::string& src, const Key& k, const toml::node& n) {
  Value v;
  v.type = k.type;
  switch (k.type) {
    case T::Int:
      if (!n.is_integer()) fail(src, k.name, std::string("must be ") + type_name(k.type));
      v.i = n.as_integer()->get();
      check_range(src, k, static_cast<double>(v.i));
      break;
    case T::Float:
      if (n.is_integer()) v.f = static_cast<double>(n.as_integer()->get());
      else if (n.is_floating_point()) v.f = n.as_floating_point()->get();
      else fail(src, k.name, std::string("must be ") + type_name(k.type));
      check_range(src, k, v.f);
      break;
    case T::Bool:
      if (!n.is_boolean()) fail(src, k.name, std::string("must be ") + type_name(k.type));
      v.b = n.as_boolean()->get();
      break;
    case T::String: {
      if (!n.is_string()) fail(src, k.name, std::string("must be ") + type_name(k.type));
      v.s = n.as_string()->get();
      const std::string ch = k.choices;
      if (!ch.empty()) {
        bool ok = false;
        std::stringstream ss(ch);
        std::string c;
        while (std::getline(ss, c, '|')) ok = ok || c == v.s;
        if (!ok) fail(src, k.name, "must be one of " + ch + ", got '" + clip(v.s) + "'");
      }
      if (v.s.empty() && std::string(k.name) != "initial.from")  // the one string whose empty value means "none"
        fail(src, k.name, "must not be empty");
      break;
    }
    case T::FloatArray: {
      if (!n.is_array()) fail(src, k.name, std::string("must be ") + type_name(k.type));
      for (const auto& e : *n.as_array()) {
        double x = 0;
        if (e.is_integer()) x = static_cast<double>(e.as_integer()->get());
        else if (e.is_floating_point()) x = e.as_floating_point()->get();
        else fail(src, k.name, std::string("must be ") + type_name(k.type));
        check_range(src, k, x);
        v.arr.push_back(x);
      }
      if (v.arr.empty()) fail(src, k.name, "must not be empty");
      break;
    }
  }
  return v;
}

std::string to_toml(const Value& v) {
  switch (v.type) {
    case T::Int: return std::to_string(v.i);
    case T::Float: {
      std::string s = fmt_num(v.f);
      if (s.find_first_of(".eEn") == std::string::npos) s += ".0";
      return s;
    }
    case T::Bool: return v.b ? "true" : "false";
    case T::String: {
      std::string o = "\"";
      for (char c : v.s) {
        if (c == '"' || c == '\\') o += '\\';
        o += c;
      }
      return o + "\"";
    }
    case T::FloatArray: {
      std::string o = "[";
      for (std::size_t q = 0; q < v.arr.size(); ++q) {
        Value e;
        e.type = T::Float;
        e.f = v.arr[q];
        o += (q ? ", " : "") + to_toml(e);
      }
      return o + "]";
    }
  }
  return "";
}

using Values = std::map<std::string, Value>;

void apply_table(const std::string& src, const toml::table& tbl, Values& vals, std::set<std::string>& given) {
  for (const auto& [sec, node] : tbl) {
    const std::string sname(sec.str());
    if (!node.is_table()) fail(src, sname, "is not a section: keys are written as [section] key = value");
    for (const auto& [key, val] : *node.as_table()) {
      const std::string full = sname + "." + std::string(key.str());
      const Key* k = find_key(full);
      if (!k) fail(src, clip(full), "is not a known key (see granular --help-keys)");
      vals[full] = convert(src, *k, val);
      given.insert(full);
    }
  }
}

void apply_set(const std::string& set, Values& vals, std::set<std::string>& given) {
  const auto eq = set.find('=');
  const std::string src = "--set " + clip(set);
  if (eq == std::string::npos || eq == 0) throw InputError(src + ": expected SECTION.KEY=VALUE");
  const std::string key = set.substr(0, eq), value = set.substr(eq + 1);
  const Key* k = find_key(key);
  if (!k) fail("--set", clip(key), "is not a known key (see granular --help-keys)");
  std::string text = "v = " + value;
  if (k->type == T::String && (value.empty() || (value.front() != '"' && value.front() != '\'')))
    text = "v = \"" + value + "\"";  // bare words are strings
  toml::table t;
  try {
    t = toml::parse(text, std::string_view("--set"));
  } catch (const toml::parse_error& e) {
    fail("--set", key, std::string("has a value that is not valid TOML: ") + std::string(e.description()));
  }
  vals[key] = convert("--set", *k, *t.get("v"));
  given.insert(key);
  // --set overrides the file: a restitution replaces the file's dampings and a damping the file's restitution
  if (key == "contact.restitution") {
    given.erase("contact.normal_damping");
    given.erase("contact.tangential_damping");
  } else if (key == "contact.normal_damping" || key == "contact.tangential_damping") {
    vals["contact.restitution"].f = -1.0;
    given.erase("contact.restitution");
  } else if (key == "system.box") {  // likewise a box replaces the file's volume fraction, and back
    given.erase("system.volume_fraction");
  } else if (key == "system.volume_fraction") {
    vals["system.box"].f = 0.0;
    given.erase("system.box");
  }
}

// user: the keys the user gave (the file's, unless it is the embedded default scene, and the --set ones), against
// which a state file's N and L are checked; null: do not read initial.from (a resolved scene already holds them).
Scene resolve(const std::string& src, Values& vals, std::set<std::string> given, const std::set<std::string>* user) {
  auto I = [&](const char* n) { return vals.at(n).i; };
  auto F = [&](const char* n) { return vals.at(n).f; };
  auto B = [&](const char* n) { return vals.at(n).b; };
  auto S = [&](const char* n) { return vals.at(n).s; };
  Scene sc;
  sc.source = src;
  sc.given = given;
  sc.dim = static_cast<int>(I("system.dimension"));
  sc.particles = I("system.particles");
  sc.R = F("system.radius");
  sc.mass = F("system.mass");
  const double vol1 = sc.dim == 3 ? 4.0 / 3.0 * kPi * sc.R * sc.R * sc.R : kPi * sc.R * sc.R;
  sc.initial_from = S("initial.from");
  if (!sc.initial_from.empty() && user) {
    // the state file decides N and L; the scene's own values count only where the user gave them, and must agree
    const InitialStateHeader h = probe_initial_state(sc.initial_from, sc.dim);
    const std::string file = "initial.from " + sc.initial_from + " (" + h.format + ")";
    if (user->count("system.particles") && I("system.particles") != h.particles)
      fail(src, "system.particles", "= " + std::to_string(I("system.particles")) + " disagrees with " + file +
                                        ", which holds " + std::to_string(h.particles) + " particles: give one of them");
    if (user->count("system.box") && F("system.box") > 0 && std::fabs(F("system.box") - h.box) > 1e-12 * h.box)
      fail(src, "system.box", "= " + fmt_num(F("system.box")) + " disagrees with " + file + ", whose box is " +
                                  fmt_num(h.box) + ": give one of them");
    const double alpha_file = static_cast<double>(h.particles) * vol1 / std::pow(h.box, sc.dim);
    if (user->count("system.volume_fraction") && !user->count("system.box") &&
        std::fabs(F("system.volume_fraction") - alpha_file) > 1e-12 * alpha_file)
      fail(src, "system.volume_fraction", "= " + fmt_num(F("system.volume_fraction")) + " disagrees with " + file +
                                              ", whose N = " + std::to_string(h.particles) + " and box " +
                                              fmt_num(h.box) + " give " + fmt_num(alpha_file) + ": give one of them");
    if (h.radius > 0 && std::fabs(h.radius - sc.R) > 1e-12 * sc.R)
      fail(src, "system.radius", "= " + fmt_num(sc.R) + " disagrees with " + file + ", whose radius is " +
                                     fmt_num(h.radius));
    vals["system.particles"].i = h.particles;
    vals["system.box"].f = h.box;
    if (!user->count("system.volume_fraction")) given.erase("system.volume_fraction");
    sc.particles = h.particles;
  }
  const double N = static_cast<double>(sc.particles);
  if (F("system.box") > 0) {
    sc.L = F("system.box");
    sc.alpha = N * vol1 / std::pow(sc.L, sc.dim);
    // both given: only when they agree (a resolved scene carries both; the box is then the exact one)
    if (given.count("system.volume_fraction") &&
        std::fabs(F("system.volume_fraction") - sc.alpha) > 1e-12 * sc.alpha)
      fail(src, "system.box", "= " + fmt_num(sc.L) + " and system.volume_fraction = " +
                                  fmt_num(F("system.volume_fraction")) + " disagree (the box gives " +
                                  fmt_num(sc.alpha) + "): give one of them");
    if (given.count("system.volume_fraction")) sc.alpha = F("system.volume_fraction");  // agree: keep its digits
    if (!(sc.alpha < (sc.dim == 3 ? 0.74 : 0.9069)))
      fail(src, "system.box", "= " + fmt_num(sc.L) + " is too small for " + std::to_string(sc.particles) +
                                  " particles (volume fraction " + fmt_num(sc.alpha) + ")");
  } else {
    sc.alpha = F("system.volume_fraction");
    if (sc.dim == 3 && !(sc.alpha < 0.74))
      fail(src, "system.volume_fraction", "must be in (0, 0.74) in 3D, got " + fmt_num(sc.alpha));
    sc.L = std::pow(N * vol1 / sc.alpha, 1.0 / sc.dim);
  }
  vals["system.volume_fraction"].f = sc.alpha;
  vals["system.box"].f = sc.L;

  sc.Y = F("contact.stiffness");
  sc.convention = S("contact.convention");
  sc.s = sc.convention == "paper" ? 0.5 : 1.0;
  sc.clamp = B("contact.clamp");
  sc.trapezoidal = S("contact.damping") == "trapezoidal";
  const double r = F("contact.restitution");
  if (r != -1.0) {
    if (!(r > 0.0 && r <= 1.0)) fail(src, "contact.restitution", "must be in (0, 1] (or -1 for unset), got " + fmt_num(r));
    const double ratio = F("contact.tangential_ratio");
    const double floor = restitution_floor(ratio);
    if (!(r > floor))
      fail(src, "contact.restitution",
           "= " + fmt_num(r) + " cannot be reached with contact.tangential_ratio = " + fmt_num(ratio) +
               ": without tangential damping r_s = 1 and r = sqrt((r_n^2 + 2) / 3) > " + fmt_num(floor) +
               "; give a larger restitution or a tangential_ratio > 0");
    sc.gamma = sc.clamp ? gamma_for_restitution_clamped(r, ratio, sc.Y, sc.s) : gamma_for_restitution(r, ratio, sc.Y, sc.s);
    if (!std::isfinite(sc.gamma))
      fail(src, "contact.restitution", "= " + fmt_num(r) + " cannot be reached with contact.tangential_ratio = " +
                                           fmt_num(ratio) + " (the normal restitution it needs underflows)");
    sc.gamma_s = ratio * sc.gamma;
    if (given.count("contact.normal_damping") || given.count("contact.tangential_damping")) {
      // both given: only when they agree (a resolved scene carries both; its dampings are then the exact ones)
      const double g = F("contact.normal_damping"), gs = F("contact.tangential_damping");
      if (std::fabs(g - sc.gamma) > 1e-9 * sc.gamma || std::fabs(gs - sc.gamma_s) > 1e-9 * sc.gamma_s + 1e-300)
        fail(src, "contact.restitution", "was given together with contact.normal_damping or tangential_damping, and "
                                         "they disagree: give one");
      sc.gamma = g;
      sc.gamma_s = gs;
    }
    sc.restitution_given = true;
    vals["contact.normal_damping"].f = sc.gamma;
    vals["contact.tangential_damping"].f = sc.gamma_s;
  } else {
    sc.gamma = F("contact.normal_damping");
    sc.gamma_s = F("contact.tangential_damping");
  }
  sc.perturbation = F("initial.perturbation");
  sc.sigma = F("initial.velocity_variance");
  sc.seed = static_cast<std::uint64_t>(I("initial.seed"));
  sc.dt = F("run.dt");
  sc.steps = I("run.steps");
  if (sc.steps > 0) {
    sc.t_end = static_cast<double>(sc.steps) * sc.dt;
    vals["run.t_end"].f = sc.t_end;
  } else {
    sc.t_end = F("run.t_end");
    const double steps = std::round(sc.t_end / sc.dt);
    if (!(steps < 9.2e18))
      fail(src, "run.t_end", "= " + fmt_num(sc.t_end) + " is " + fmt_num(steps) + " steps of run.dt = " + fmt_num(sc.dt) +
                                 ": more than a 64-bit step count holds (9.2e18)");
    sc.steps = static_cast<std::int64_t>(steps);
    if (sc.steps < 1) fail(src, "run.t_end", "= " + fmt_num(sc.t_end) + " is shorter than one time step run.dt");
  }
  sc.skin = F("neighbor.skin");
  sc.adapt_steps = I("neighbor.adapt_steps");
  sc.free_flight = B("neighbor.free_flight");
  sc.task_block = I("tasks.block");
  sc.task_order_seed = I("tasks.order_seed");
  sc.analysis = B("analysis.enabled");
  sc.samples = static_cast<int>(I("analysis.samples"));
  sc.spacing = S("analysis.spacing");
  sc.t_first = F("analysis.t_first");
  sc.grid = static_cast<int>(I("analysis.grid"));
  sc.cic = S("analysis.density") == "cic";
  sc.pdf = B("analysis.pdf");
  sc.pdf_bins = static_cast<int>(I("analysis.pdf_bins"));
  sc.spectrum = B("analysis.spectrum");
  sc.fractal = B("analysis.fractal");
  sc.fractal_thresholds = vals.at("analysis.fractal_thresholds").arr;
  sc.fractal_grid = static_cast<int>(I("analysis.fractal_grid"));
  if (sc.fractal_grid == 0) {
    // about 8 particles per cell: fine enough for >= 4 box sizes at the paper's size, coarse enough that
    // {rho >= 3.5 rho_m} is not shot noise
    sc.fractal_grid = static_cast<int>(std::max(2.0, std::min(1024.0, std::round(std::pow(N / 8.0, 1.0 / sc.dim)))));
    vals["analysis.fractal_grid"].i = sc.fractal_grid;
  } else if (sc.fractal_grid < 2) {
    fail(src, "analysis.fractal_grid", "must be 0 (automatic) or at least 2, got " + std::to_string(sc.fractal_grid));
  }
  sc.fields = B("analysis.fields");
  sc.snapshot = B("analysis.snapshot");
  sc.fit_start = F("analysis.fit_start");
  sc.fit_end = F("analysis.fit_end");
  sc.growth_start = F("analysis.growth_start");
  sc.restitution_phases = static_cast<int>(I("analysis.restitution_phases"));
  sc.out_dir = S("output.dir");
  sc.progress_seconds = F("output.progress");
  sc.checkpoint_every = F("output.checkpoint_every");
  sc.checkpoint_steps = I("output.checkpoint_steps");
  sc.checkpoint_wall = F("output.checkpoint_wall");
  sc.keep = static_cast<int>(I("output.keep"));
  sc.walltime = F("output.walltime");
  sc.checkpoint_at_end = B("output.checkpoint_at_end");
  sc.max_overlap_fraction = F("stability.max_overlap");
  sc.check_energy = B("stability.check_energy");
  sc.balance = B("balance.enabled");
  sc.balance_threshold = F("balance.threshold");
  sc.balance_by_work = S("balance.by") != "particles";
  sc.balance_by_time = S("balance.by") == "time";
  sc.balance_every = static_cast<int>(I("balance.every"));

  // cross-key rules
  if (sc.dim == 2 && sc.alpha >= 0.9069)
    fail(src, "system.volume_fraction", "must be below 0.9069 (hexagonal packing) in 2D, got " + fmt_num(sc.alpha));
  const double n_side = std::ceil(std::pow(N, 1.0 / sc.dim) - 1e-9);
  const double spacing = sc.L / n_side;
  if (sc.initial_from.empty() && spacing * (1.0 - sc.perturbation) < 2.0 * sc.R)
    fail(src, "system.volume_fraction",
         "= " + fmt_num(sc.alpha) + " is more than the cubic start lattice holds with initial.perturbation = " +
             fmt_num(sc.perturbation) + ": lattice spacing " + fmt_num(spacing) + " times (1 - perturbation) is below 2R; " +
             "the limit is " + fmt_num(sc.alpha * std::pow(spacing * (1.0 - sc.perturbation) / (2.0 * sc.R), sc.dim)));
  if (sc.fit_end > 0 && sc.fit_start >= 0 && sc.fit_end <= sc.fit_start)
    fail(src, "analysis.fit_end", "must be after analysis.fit_start");
  if (sc.fit_end > 0 && sc.growth_start >= 0 && sc.fit_end <= sc.growth_start)
    fail(src, "analysis.fit_end", "must be after analysis.growth_start");

  std::ostringstream t, j;
  std::string section;
  t << "# resolved scene (every key) from " << src << "\n";
  j << "{";
  bool first_sec = true;
  std::string jsec;
  std::vector<const Key*> ordered;  // grouped by section (TOML allows a table header once), schema order inside
  for (const auto& k : schema()) {
    const std::string sec = std::string(k.name).substr(0, std::string(k.name).find('.'));
    bool seen = false;
    for (const Key* o : ordered) seen = seen || std::string(o->name).rfind(sec + ".", 0) == 0;
    if (seen) continue;
    for (const auto& m : schema())
      if (std::string(m.name).rfind(sec + ".", 0) == 0) ordered.push_back(&m);
  }
  for (const Key* kp : ordered) {
    const Key& k = *kp;
    const std::string name = k.name;
    const std::string sec = name.substr(0, name.find('.')), key = name.substr(name.find('.') + 1);
    if (sec != section) {
      t << "\n[" << sec << "]\n";
      if (!first_sec) j << "},";
      j << "\"" << sec << "\":{";
      first_sec = false;
      section = sec;
      jsec.clear();
    }
    const std::string val = to_toml(vals.at(name));
    t << key << " = " << val << "\n";
    j << jsec << "\"" << key << "\":" << (vals.at(name).type == T::String ? val : (vals.at(name).type == T::Float && !std::isfinite(vals.at(name).f) ? "null" : val));
    jsec = ",";
  }
  j << "}}";
  sc.resolved = t.str();
  sc.resolved_json = j.str();
  return sc;
}

Values defaults() {
  Values vals;
  for (const auto& k : schema()) {
    toml::table t = toml::parse(std::string("v = ") + k.def);
    vals[k.name] = convert("<schema>", k, *t.get("v"));
  }
  return vals;
}

Scene load_from(const std::string& text, const std::string& src, const std::vector<std::string>& sets,
                bool read_state) {
  Values vals = defaults();
  std::set<std::string> given;
  toml::table tbl;
  try {
    tbl = toml::parse(text, std::string_view(src));
  } catch (const toml::parse_error& e) {
    const auto& b = e.source().begin;
    throw InputError(src + ":" + std::to_string(b.line) + ":" + std::to_string(b.column) + ": " +
                     std::string(e.description()));
  }
  apply_table(src, tbl, vals, given);
  // On the command line, a restitution and a damping are a conflict, as they are inside one file (a --set
  // otherwise wins over the file, and the last --set over earlier ones).
  std::string set_r, set_damping;
  for (const auto& s : sets) {
    const std::string key = s.substr(0, s.find('=')), value = s.find('=') == std::string::npos ? "" : s.substr(s.find('=') + 1);
    if (key == "contact.restitution") set_r = std::strtod(value.c_str(), nullptr) == -1.0 ? "" : value;
    if (key == "contact.normal_damping" || key == "contact.tangential_damping") set_damping = key;
  }
  if (!set_r.empty() && !set_damping.empty())
    fail("--set", "contact.restitution", "= " + clip(set_r) + " was given together with --set " + set_damping +
                                         ": give one (the restitution sets the dampings)");
  std::set<std::string> user;  // the embedded default scene's keys are defaults, not the user's
  if (src != "<default scene>") user = given;
  for (const auto& s : sets) {
    apply_set(s, vals, given);
    user.insert(s.substr(0, s.find('=')));
  }
  for (auto it = user.begin(); it != user.end();) it = given.count(*it) ? std::next(it) : user.erase(it);
  return resolve(src, vals, given, read_state ? &user : nullptr);
}

}  // namespace

const char* default_scene_text() {
  return R"(# The embedded default scene: the paper's clustering scene (Chen, Deng, Nie, Tu), scaled down to
# 32768 particles, to t = 100 (250000 steps): about a minute on 2 cores.
[system]
dimension = 3
particles = 32768
volume_fraction = 0.074

[contact]
stiffness = 1e5
normal_damping = 102.0
tangential_damping = 51.0
convention = "paper"

[initial]
perturbation = 0.1
velocity_variance = 4.0

[run]
dt = 4e-4
t_end = 100.0

[analysis]
grid = 16    # divides the 32^3 start lattice: 8 sites per sub-box, so the t = 0 PDF is one bin (delta rho^2 = 0)
)";
}

Scene load_scene(const std::string& file, const std::vector<std::string>& sets) {
  if (file.empty()) return load_from(default_scene_text(), "<default scene>", sets, true);
  std::error_code ec;
  if (std::filesystem::is_directory(file, ec)) throw InputError(file + ": is a folder, not a scene file");
  std::FILE* f = std::fopen(file.c_str(), "rb");
  if (!f) throw InputError(file + ": cannot open the scene file (" + std::strerror(errno) + ")");
  std::string text;
  char buf[4096];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, f)) > 0;) text.append(buf, n);
  const bool bad = std::ferror(f) != 0;
  const int err = errno;
  std::fclose(f);
  if (bad) throw InputError(file + ": cannot read the scene file (" + std::strerror(err) + ")");
  return load_from(text, file, sets, true);
}

Scene load_scene_text(const std::string& text, const std::string& source, const std::vector<std::string>& sets) {
  return load_from(text, source, sets, false);
}

std::string scene_key_help() {
  std::ostringstream o;
  for (const auto& k : schema()) {
    o << "  " << k.name << " = " << k.def << "    " << k.help;
    if (*k.choices) o << " (" << k.choices << ")";
    o << "\n";
  }
  return o.str();
}

bool is_physics_key(const std::string& key) {
  const Key* k = find_key(key);
  return k && k->physics;
}

}  // namespace granular
