// C++17 host: the header compiles as C++ (extern "C" guards) and the static library links.
#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "point_mass.h"
#include "tfms3.h"

struct AgentDeleter {
    void operator()(tfms3_agent *a) const { tfms3_agent_free(a); }
};
using AgentPtr = std::unique_ptr<tfms3_agent, AgentDeleter>;
struct ConfigDeleter {
    void operator()(tfms3_config *c) const { tfms3_config_free(c); }
};
using ConfigPtr = std::unique_ptr<tfms3_config, ConfigDeleter>;

int main() {
    int passed = 0, failed = 0;
    auto check = [&](bool ok, const char *what) {
        if (ok) {
            passed++;
        } else {
            failed++;
            std::printf("FAIL: %s (%s)\n", what, tfms3_last_error_message());
        }
    };
    tfms3_config *raw_cfg = nullptr;
    check(tfms3_config_new(&raw_cfg) == TFMS3_OK, "config_new");
    ConfigPtr cfg(raw_cfg);
    check(tfms3_config_set(cfg.get(), "variant", "td3") == TFMS3_OK, "config_set");
    check(tfms3_config_set(cfg.get(), "hidden_sizes", "32,32") == TFMS3_OK, "hidden");
    check(tfms3_config_set(cfg.get(), "start_steps", "100") == TFMS3_OK, "start_steps");
    tfms3_agent *raw = nullptr;
    check(tfms3_agent_new(cfg.get(), 1, 1, PM_LOW, PM_HIGH, &raw) == TFMS3_OK, "agent_new");
    AgentPtr agent(raw);
    point_mass p{};
    tfms3_env env = pm_env(&p);
    check(tfms3_train(agent.get(), &env, 300, nullptr, nullptr) == TFMS3_OK, "train");
    std::vector<double> obs{0.25}, act(1);
    check(tfms3_act(agent.get(), obs.data(), 1, act.data(), 1) == TFMS3_OK, "act");
    check(std::isfinite(act[0]) && act[0] >= -1.0 && act[0] <= 1.0, "action in bounds");
    tfms3_stats st{};
    check(tfms3_agent_stats(agent.get(), &st) == TFMS3_OK && st.env_steps == 300, "stats");
    std::printf("test_link_cpp: %d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
