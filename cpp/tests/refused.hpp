#pragma once
// The check every "bad parameters are refused by name" test makes.
#include <gtest/gtest.h>

#include <stdexcept>
#include <string>

namespace amsmc::testing {

/// Constructing a T from `p` must throw std::invalid_argument naming `name`.
template <class T, class Parameters>
void expect_construction_refused(const Parameters& p, const std::string& name) {
  try {
    T object(p);
    ADD_FAILURE() << "accepted, expected a refusal naming " << name;
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find(name), std::string::npos) << error.what();
  }
}

}  // namespace amsmc::testing
