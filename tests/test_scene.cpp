// Scenes: the resolved scene (what checkpoints carry) reads back to the same scene, every key once.
#include <gtest/gtest.h>

#include "app/scene.hpp"
#include "kernels/errors.hpp"

using namespace granular;

TEST(Scene, ResolvedTextReadsBackIdentically) {
  const Scene a = load_scene("", {"system.particles=4000", "contact.restitution=0.43", "balance.every=3",
                                  "analysis.fractal_thresholds=[1.0, 2.0, 3.5]", "contact.convention=literal"});
  const Scene b = load_scene_text(a.resolved, "<resolved>", {});
  EXPECT_EQ(b.resolved.substr(b.resolved.find('\n')), a.resolved.substr(a.resolved.find('\n')));
  EXPECT_EQ(b.L, a.L);
  EXPECT_EQ(b.gamma, a.gamma);
  EXPECT_EQ(b.gamma_s, a.gamma_s);
  EXPECT_EQ(b.convention, "literal");
  EXPECT_EQ(b.balance_every, 3);
  EXPECT_EQ(b.fractal_thresholds.size(), 3u);
  // each section header appears once
  for (const char* sec : {"[system]", "[contact]", "[initial]", "[run]", "[neighbor]", "[analysis]", "[output]",
                          "[balance]", "[stability]"}) {
    const auto first = a.resolved.find(sec);
    ASSERT_NE(first, std::string::npos) << sec;
    EXPECT_EQ(a.resolved.find(sec, first + 1), std::string::npos) << sec;
  }
}

TEST(Scene, SetOverridesTheFile) {
  // the default scene gives dampings and a volume fraction; --set restitution / box replace them
  const Scene s = load_scene("", {"contact.restitution=0.6", "system.box=100"});
  EXPECT_TRUE(s.restitution_given);
  EXPECT_EQ(s.L, 100.0);
  EXPECT_THROW(load_scene("", {"system.nosuchkey=1"}), InputError);
}
