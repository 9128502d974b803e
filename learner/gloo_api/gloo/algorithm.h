// Declarations for ProcessGroupGloo.hpp only; see learner/gloo_api/README.md.
#pragma once
