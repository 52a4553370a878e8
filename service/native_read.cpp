// Bulk reads of SUMO vehicle state for fleetsafe's run loop (see service/native_read.py).
//
// The same libsumo C++ getters the Python bindings call, looped here over the step's vehicle
// ids into caller-owned arrays: no Python string conversion and no Python float per value.
// Linked against the libsumo module Python has loaded (same library, same simulation).
// Every function returns 0 on success, -1 when SUMO raised and -3 for a row outside the ids (the
// caller then reads the same values through the Python bindings, which raise SUMO's own error).

#include <libsumo/Lane.h>
#include <libsumo/Vehicle.h>

#include <algorithm>
#include <limits>
#include <string>
#include <unordered_map>
#include <vector>

namespace {

std::vector<std::string> g_ids;                 // this step's vehicle ids, in row order
std::unordered_map<std::string, long> g_row;    // id -> row
std::vector<std::string> g_lanes;               // lanes whose vehicle lists give lane codes

void split(const char* joined, long n_bytes, std::vector<std::string>& out) {
    out.clear();
    const char* p = joined;
    const char* end = joined + n_bytes;
    while (p < end) {
        std::string s(p);
        p += s.size() + 1;
        out.push_back(std::move(s));
    }
}

// Acceleration [m/s^2] of row i, 0 where SUMO has none (it reports -2^30).
double read_accel(long i) {
    const double a = libsumo::Vehicle::getAcceleration(g_ids[i]);
    return a < -1e6 ? 0.0 : a;
}

const double kUnread = std::numeric_limits<double>::quiet_NaN();  // an acceleration not read

}  // namespace

extern "C" {

// Interface version (the Python side checks it after loading a cached build).
int fsr_version() { return 5; }

// The step's vehicle ids, NUL-separated; returns how many were read.
long fsr_set_ids(const char* joined, long n_bytes) {
    split(joined, n_bytes, g_ids);
    g_row.clear();
    g_row.reserve(g_ids.size() * 2);
    for (long i = 0; i < static_cast<long>(g_ids.size()); ++i) g_row.emplace(g_ids[i], i);
    return static_cast<long>(g_ids.size());
}

// The lanes whose vehicle lists `fsr_lanes` reads (code k = the k-th lane).
long fsr_set_lanes(const char* joined, long n_bytes) {
    split(joined, n_bytes, g_lanes);
    return static_cast<long>(g_lanes.size());
}

// Lane codes, from the lanes' vehicle lists, of the `fsr_set_ids` rows whose lane positions [m]
// are `pos`: each row's lane code (code k = the k-th lane of `fsr_set_lanes`; `fill` = on none
// of them), and, where the lists give them, the rows sorted by (lane code, lane position) with
// each row's same-lane leader (the next row of its lane in that order, -1: none). SUMO keeps a
// lane's vehicles from its back to its front; the order is claimed (return 1) only when each row
// is listed once and the positions strictly increase along each list. Rows on no lane at all
// (SUMO took them off the network, lane "") keep `fill`, the code of "on no lane", which is
// above every listed lane's: they come last, by position (ties by row, as a stable sort puts
// them), one another's leaders as a sort would make them. Returns 0 when the order is not
// claimed (`order` and `leader` mean nothing; rows still at `fill` may be on a lane the caller
// has not listed), -2 when a lane lists a vehicle that is not among the ids, -1 when SUMO raised.
int fsr_lanes(long long fill, const double* pos, long long* code, long long* order,
              long long* leader) {
    const long n = static_cast<long>(g_ids.size());
    try {
        for (long i = 0; i < n; ++i) code[i] = fill;
        bool sorted = true;
        long m = 0;
        const long n_lanes = static_cast<long>(g_lanes.size());
        for (long k = 0; k < n_lanes; ++k) {
            const std::vector<std::string> on = libsumo::Lane::getLastStepVehicleIDs(g_lanes[k]);
            long prev = -1;
            for (const std::string& vid : on) {
                auto it = g_row.find(vid);
                if (it == g_row.end()) return -2;
                const long row = it->second;
                if (sorted) {
                    // Listed before (its code is no longer the fill), out of order, or NaN.
                    if (code[row] != fill || !(prev < 0 || pos[row] > pos[prev]) || m >= n) {
                        sorted = false;
                    } else {
                        order[m++] = row;
                        leader[row] = -1;
                        if (prev >= 0) leader[prev] = row;
                    }
                }
                prev = row;
                code[row] = k;
            }
        }
        if (!sorted) return 0;
        std::vector<long> off;  // rows on none of the listed lanes, in row order
        for (long i = 0; i < n; ++i) {
            if (code[i] != fill) continue;
            if (!libsumo::Vehicle::getLaneID(g_ids[i]).empty() || pos[i] != pos[i]) return 0;
            off.push_back(i);
        }
        std::stable_sort(off.begin(), off.end(), [pos](long a, long b) { return pos[a] < pos[b]; });
        for (std::size_t j = 0; j < off.size(); ++j) {
            order[m++] = off[j];
            leader[off[j]] = j + 1 < off.size() ? off[j + 1] : -1;
        }
        return m == n ? 1 : 0;
    } catch (...) {
        return -1;
    }
}

// One step's state of every vehicle, n = the number of ids, into `f` (float64) and `ix` (int64):
//   f[0, n)   speed [m/s], negative speeds as 0 (numpy's maximum(v, 0): -0 as 0, NaN kept);
//   f[n, 2n)  lane position [m];
//   f[2n, 3n) with `want_accel` 1: acceleration [m/s^2] (0 where SUMO has none: it reports
//             -2^30, as `service.sumo_adapter.sumo_accel` replaces it); with `want_accel` 2
//             the same for the members of the pairs below only (followers and leaders, each
//             read once), NaN for every other row and for all of them where no pairs were
//             gathered (the order not claimed, or no `flag`): SUMO never reports NaN;
//   with `want_lanes`: ix[0, 3n) the lane codes, order and leaders as `fsr_lanes` gives them
//   (and its return value);
//   with `flag` too (and the accelerations, and the order claimed): the same-lane pairs of the
//   rows whose slot is flagged (`flag[slot[i]]` != 0; a slot at or past `n_flags` is not) and
//   that have a leader, in row order: ix[3n + j] the follower, ix[4n + j] its leader and
//   f[(3 + c) n + j] for c = 0..4 the gap [m] (leader's lane position - its length [m, from
//   `length`] - the follower's, in that order), the follower's and the leader's speed and
//   acceleration; ix[5n] = the number of pairs (-1: not computed).
// Returns 0 (order not claimed, or no lanes asked for), 1 (claimed), or -1 when SUMO raised.
int fsr_read(long long fill, double* f, long long* ix, int want_accel, int want_lanes,
             const unsigned char* flag, long n_flags, const long long* slot,
             const double* length) {
    const long n = static_cast<long>(g_ids.size());
    double* speed = f;
    double* pos = f + n;
    double* accel = want_accel ? f + 2 * n : nullptr;
    const bool all_accel = want_accel == 1;
    try {
        for (long i = 0; i < n; ++i) {
            const double v = libsumo::Vehicle::getSpeed(g_ids[i]);
            speed[i] = (v > 0.0 || v != v) ? v : 0.0;
            pos[i] = libsumo::Vehicle::getLanePosition(g_ids[i]);
            if (all_accel) accel[i] = read_accel(i);
        }
    } catch (...) {
        return -1;
    }
    if (accel != nullptr && !all_accel) std::fill(accel, accel + n, kUnread);
    if (!want_lanes) return 0;
    long long* leader = ix + 2 * n;
    const int got = fsr_lanes(fill, pos, ix, ix + n, leader);
    if (flag == nullptr) return got;
    ix[5 * n] = -1;
    if (got != 1 || accel == nullptr) return got;
    long k = 0;
    try {
        for (long i = 0; i < n; ++i) {
            const long long s = slot[i];
            const long long j = leader[i];
            if (j < 0 || s < 0 || s >= n_flags || flag[s] == 0) continue;
            if (!all_accel) {
                if (accel[i] != accel[i]) accel[i] = read_accel(i);
                if (accel[j] != accel[j]) accel[j] = read_accel(j);
            }
            ix[3 * n + k] = i;
            ix[4 * n + k] = j;
            f[3 * n + k] = pos[j] - length[j] - pos[i];
            f[4 * n + k] = speed[i];
            f[5 * n + k] = speed[j];
            f[6 * n + k] = accel[i];
            f[7 * n + k] = accel[j];
            ++k;
        }
    } catch (...) {
        return -1;
    }
    ix[5 * n] = k;
    return got;
}

// Acceleration [m/s^2] of the vehicles in `rows` (SUMO's raw value).
int fsr_accel(const long long* rows, long m, double* out) {
    const long long n = static_cast<long long>(g_ids.size());
    for (long j = 0; j < m; ++j)
        if (rows[j] < 0 || rows[j] >= n) return -3;
    try {
        for (long j = 0; j < m; ++j) out[j] = libsumo::Vehicle::getAcceleration(g_ids[rows[j]]);
    } catch (...) {
        return -1;
    }
    return 0;
}

// Front-bumper centre (x, y) [m] into xy (m x 2) and, when `angle` is not null, the compass
// angle [deg] of the vehicles in `rows` (every vehicle when `rows` is null).
int fsr_geometry(const long long* rows, long m, double* xy, double* angle) {
    const long long n = static_cast<long long>(g_ids.size());
    if (rows != nullptr)
        for (long j = 0; j < m; ++j)
            if (rows[j] < 0 || rows[j] >= n) return -3;
    try {
        if (rows == nullptr) m = static_cast<long>(g_ids.size());
        for (long j = 0; j < m; ++j) {
            const std::string& vid = g_ids[rows == nullptr ? j : rows[j]];
            const libsumo::TraCIPosition p = libsumo::Vehicle::getPosition(vid);
            xy[2 * j] = p.x;
            xy[2 * j + 1] = p.y;
            if (angle != nullptr) angle[j] = libsumo::Vehicle::getAngle(vid);
        }
    } catch (...) {
        return -1;
    }
    return 0;
}

}  // extern "C"
