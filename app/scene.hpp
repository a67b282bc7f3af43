// Scenes: TOML files (toml++), every key overridable with --set, all validated against one schema, with the
// quantities that follow from them (box side, contact law, restitution, collision time).
#pragma once
#include <cstdint>
#include <set>
#include <string>
#include <vector>

#include "kernels/contact.hpp"
#include "kernels/restitution.hpp"

namespace granular {

struct Scene {
  // system
  int dim = 3;
  std::int64_t particles = 0;
  double alpha = 0, L = 0, R = 1, mass = 1;
  // contact
  double Y = 0, gamma = 0, gamma_s = 0;
  std::string convention = "paper";
  double s = 0.5;  // force scale of the convention (contact.hpp)
  bool clamp = false;
  bool restitution_given = false;
  // initial state
  double perturbation = 0, sigma = 0;
  std::uint64_t seed = 0;
  std::string initial_from;  // initial.from: a state file instead of the lattice (io/initial_state.hpp); "" none
  // run
  double dt = 0, t_end = 0;
  std::int64_t steps = 0;  // number of steps to run (derived from t_end unless run.steps is given)
  double skin = 0;               // the most the list skin can be: the cells and the halo are cut for it
  std::int64_t adapt_steps = 0;  // the steps a list aims to last (the skin that adapts); 0: the skin is `skin`
  bool free_flight = true;  // the force loop's free-flight gate (kernels/force.hpp FreeFlight)
  std::int64_t task_block = 65536;  // particles per block of the step's tasks (about)
  std::int64_t task_order_seed = 0; // 0: tasks created in block order; else shuffled per step from this seed
  // analysis
  bool analysis = true;
  int samples = 40;
  std::string spacing = "log";
  double t_first = 0.1;
  int grid = 32;
  int fractal_grid = 0;  // resolved: never 0 after load_scene
  bool cic = false, pdf = true, spectrum = true, fractal = true, fields = true, snapshot = true;
  int pdf_bins = 60, restitution_phases = 16;
  std::vector<double> fractal_thresholds;
  double fit_start = -1, fit_end = -1, growth_start = -1;
  // output
  std::string out_dir = "out";
  double progress_seconds = 10;
  double checkpoint_every = 0, checkpoint_wall = 0, walltime = 0;
  std::int64_t checkpoint_steps = 0;
  int keep = 2;
  bool checkpoint_at_end = true;
  // stability
  double max_overlap_fraction = 0.2;
  bool check_energy = true;
  // load balance
  bool balance = true;
  double balance_threshold = 1.1;
  bool balance_by_work = true;  // load = 1 + list entries per particle (else: particles)
  bool balance_by_time = true;  // and times the rank's measured compute seconds per unit of load (and team shares)
  int balance_every = 10;

  std::string source;    // where it came from (file name or "<default scene>")
  std::string resolved;  // the resolved scene, every key, as TOML text
  std::string resolved_json;
  std::set<std::string> given;  // keys set by the file or --set

  bool trapezoidal = false;  // contact.damping = "trapezoidal"
  ContactLaw law() const {
    ContactLaw c = make_contact_law(R, Y, gamma, gamma_s, s, clamp);
    if (trapezoidal) c.set_trapezoidal(dt);
    return c;
  }
  // the clamped model's own exact values with contact.clamp (restitution.hpp)
  ExactRestitution exact() const { return exact_restitution(Y, gamma, gamma_s, s, clamp); }
};

// Parses and validates. file empty: the embedded default scene. sets: "section.key=value" strings.
// Throws InputError with one line naming the file, the key and the rule it broke.
Scene load_scene(const std::string& file, const std::vector<std::string>& sets);
// From a resolved scene text (a checkpoint's), with further --set overrides. It does not read initial.from: the
// resolved scene already holds the file's N and L.
Scene load_scene_text(const std::string& text, const std::string& source, const std::vector<std::string>& sets);

const char* default_scene_text();
// The schema as "key type default: help" lines, for --help and the README.
std::string scene_key_help();
// Physics keys: a restart may not change these unless asked for explicitly.
bool is_physics_key(const std::string& key);

}  // namespace granular
