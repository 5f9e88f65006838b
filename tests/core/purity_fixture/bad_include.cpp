// Fixture for the core/purity check: this file would break the rule, so the
// check run over this folder must fail (test core/purity-detects-violation).
#include <opencv2/core.hpp>
