// The surface polynomial's stability checks against polynomials whose roots
// are known in closed form.
#include <gtest/gtest.h>

#include "amsmc/core/hurwitz.hpp"

namespace amsmc {
namespace {

// Ascending coefficients of prod (p - r_i) for real roots r_i.
std::vector<double> from_roots(const std::vector<double>& roots) {
  std::vector<double> c = {1.0};
  for (double r : roots) {
    std::vector<double> next(c.size() + 1, 0.0);
    for (std::size_t i = 0; i < c.size(); ++i) {
      next[i + 1] += c[i];
      next[i] -= r * c[i];
    }
    c = next;
  }
  return c;
}

struct RootCase {
  std::vector<double> roots;
  bool hurwitz;
};

class HurwitzFromRoots : public ::testing::TestWithParam<RootCase> {};

TEST_P(HurwitzFromRoots, RouthAgreesWithTheRoots) {
  EXPECT_EQ(polynomial_is_hurwitz(from_roots(GetParam().roots)), GetParam().hurwitz);
}

INSTANTIATE_TEST_SUITE_P(Table, HurwitzFromRoots,
                         ::testing::Values(RootCase{{-1.0}, true}, RootCase{{2.0}, false},
                                           RootCase{{-40.0, -40.0}, true}, RootCase{{-1.0, 0.5}, false},
                                           RootCase{{-1.0, -2.0, -3.0}, true}, RootCase{{-1.0, -2.0, 0.1}, false},
                                           RootCase{{-1.0, -2.0, -3.0, -4.0, -5.0}, true},
                                           RootCase{{-1.0, -2.0, -3.0, -4.0, 5.0}, false}));

TEST(Hurwitz, ComplexPairsOnEitherSideOfTheAxis) {
  // (p^2 + 2 a p + a^2 + w^2)(p + 1): roots -a +- jw and -1.
  auto poly = [](double a) {
    const double w = 3.0;
    return std::vector<double>{a * a + w * w, a * a + w * w + 2.0 * a, 2.0 * a + 1.0, 1.0};
  };
  EXPECT_TRUE(polynomial_is_hurwitz(poly(0.5)));
  EXPECT_FALSE(polynomial_is_hurwitz(poly(-0.5)));
  // All coefficients positive but unstable: p^3 + p^2 + p + 2 (c2 c1 < c0).
  EXPECT_FALSE(polynomial_is_hurwitz({2.0, 1.0, 1.0, 1.0}));
}

TEST(Hurwitz, SurfaceOfOrderThreeIsHurwitzIffSlopesArePositive) {
  EXPECT_TRUE(surface_is_hurwitz(Eigen::Vector2d(1600.0, 80.0)));
  EXPECT_FALSE(surface_is_hurwitz(Eigen::Vector2d(-1.0, 80.0)));
  EXPECT_FALSE(surface_is_hurwitz(Eigen::Vector2d(1600.0, 0.0)));
}

TEST(Hurwitz, KharitonovBoxOfCubicsDetectsAnUnstableCorner) {
  // h = p^3 + c3 p^2 + c2 p + c1 is Hurwitz iff c3 c2 > c1 (all positive).
  const Eigen::Vector3d lower(1.0, 2.0, 2.0);
  EXPECT_TRUE(surface_box_is_hurwitz(lower, Eigen::Vector3d(3.0, 3.0, 3.0)));   // worst 2*2 > 3
  EXPECT_FALSE(surface_box_is_hurwitz(lower, Eigen::Vector3d(5.0, 3.0, 3.0)));  // corner 2*2 < 5
}

}  // namespace
}  // namespace amsmc
