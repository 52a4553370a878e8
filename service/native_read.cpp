// Bulk reads of SUMO vehicle state for fleetsafe's run loop (see service/native_read.py).
//
// The same libsumo C++ getters the Python bindings call, looped here over the step's vehicle
// ids into caller-owned arrays: no Python string conversion and no Python float per value.
// Linked against the libsumo module Python has loaded (same library, same simulation).
// Every function returns 0 on success, -1 when SUMO raised and -3 for a row outside the ids (the
// caller then reads the same values through the Python bindings, which raise SUMO's own error).

#include <libsumo/Lane.h>
#include <libsumo/Vehicle.h>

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

}  // namespace

extern "C" {

// Interface version (the Python side checks it after loading a cached build).
int fsr_version() { return 2; }

// The step's vehicle ids, NUL-separated; returns how many were read.
long fsr_set_ids(const char* joined, long n_bytes) {
    split(joined, n_bytes, g_ids);
    g_row.clear();
    g_row.reserve(g_ids.size() * 2);
    for (long i = 0; i < static_cast<long>(g_ids.size()); ++i) g_row.emplace(g_ids[i], i);
    return static_cast<long>(g_ids.size());
}

// The lanes whose vehicle lists `fsr_lane_codes` reads (code k = the k-th lane).
long fsr_set_lanes(const char* joined, long n_bytes) {
    split(joined, n_bytes, g_lanes);
    return static_cast<long>(g_lanes.size());
}

// Speed [m/s] and lane position [m] of every vehicle.
int fsr_speed_pos(double* speed, double* pos) {
    try {
        const long n = static_cast<long>(g_ids.size());
        for (long i = 0; i < n; ++i) {
            speed[i] = libsumo::Vehicle::getSpeed(g_ids[i]);
            pos[i] = libsumo::Vehicle::getLanePosition(g_ids[i]);
        }
    } catch (...) {
        return -1;
    }
    return 0;
}

// Speed [m/s], lane position [m] and acceleration [m/s^2] (SUMO's raw value) of every vehicle.
int fsr_speed_pos_accel(double* speed, double* pos, double* accel) {
    try {
        const long n = static_cast<long>(g_ids.size());
        for (long i = 0; i < n; ++i) {
            speed[i] = libsumo::Vehicle::getSpeed(g_ids[i]);
            pos[i] = libsumo::Vehicle::getLanePosition(g_ids[i]);
            accel[i] = libsumo::Vehicle::getAcceleration(g_ids[i]);
        }
    } catch (...) {
        return -1;
    }
    return 0;
}

// Lane code of every vehicle from the lanes' vehicle lists; rows on none of them keep `code`'s
// value. Returns -2 when a lane lists a vehicle that is not among the ids.
int fsr_lane_codes(long long* code) {
    try {
        const long n_lanes = static_cast<long>(g_lanes.size());
        for (long k = 0; k < n_lanes; ++k) {
            const std::vector<std::string> on = libsumo::Lane::getLastStepVehicleIDs(g_lanes[k]);
            for (const std::string& vid : on) {
                auto it = g_row.find(vid);
                if (it == g_row.end()) return -2;
                code[it->second] = k;
            }
        }
    } catch (...) {
        return -1;
    }
    return 0;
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
