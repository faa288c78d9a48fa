// The native backend: whole control frames of B robots on Pinocchio's C++ API.
//
// The same physics as dynamics/torch_backend.py, law by law (contact.py and servo.py describe
// the laws): per substep Pinocchio's kinematics, mass matrix (crba), bias (nonLinearEffects)
// and the Jacobians of the contact spheres in the solve; penalty contact, servos and joint stops with their springs and damping
// taken implicitly; torque limits, friction discs and the unilateral normal force as one convex
// minimisation by Newton's method, each solve by Pinocchio's tree-sparse Cholesky of
// M + h J^T G J + h D; semi-implicit
// Euler. One call steps every robot through a frame; robots are split over threads.
// Contact spheres (points: the feet first, then, for whole-body contact, the corners and
// spheres of every link's collision shapes) sit on joints. Broadphase (speculative): a sphere
// enters the solve if it is in the ground at the substep's start or would be at its end (by its
// velocity at the start, then by the solved velocity); the law gives any other no force, so it is
// exactly absent, and the solve's answer is the torch twin's over every sphere.
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/cholesky.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace nb = nanobind;
namespace pin = pinocchio;
using Eigen::Index;
using Vec = Eigen::VectorXd;
using Mat = Eigen::MatrixXd;
using Vec3 = Eigen::Vector3d;

template <typename T> using Array = nb::ndarray<T, nb::numpy, nb::c_contig, nb::device::cpu>;

struct Contact {
  double stiffness, damping, tangential_stiffness, tangential_damping, friction;
};
struct Servo {
  double position_gain, velocity_gain, max_velocity, stop_stiffness, stop_damping;
};

// The laws of contact.py and servo.py, one point or joint at a time: the substep below calls
// them, and the module exposes them (batched) so that tests hold them against the torch twin.
namespace laws {
// contact.contact_forces for a sphere in the solve, assumed to stick: the implicit normal
// spring-damper on its depth, for any start depth (above the ground: depth < 0), with the full
// gain; friction (the tangential spring, the disc's fn) only where its start-of-substep law pushes.
struct ContactForce {
  Vec3 force, gain;
  double fn;
};
inline ContactForce contact(const Contact &c, double h, const Vec3 &pos, const Vec3 &vel, double depth,
                            double anchor_x, double anchor_y) {
  const double vz = vel.z();
  const bool pushing = depth > 0.0 && c.stiffness * depth > c.damping * vz;
  const double gz = c.damping + h * c.stiffness;
  const double gt = pushing ? c.tangential_damping + h * c.tangential_stiffness : 0.0;
  const double kt = pushing ? -c.tangential_stiffness : 0.0;
  return {Vec3(kt * (pos.x() - anchor_x) - gt * vel.x(), kt * (pos.y() - anchor_y) - gt * vel.y(),
               c.stiffness * depth + c.damping * std::min(depth, 0.0) / h - gz * vz),
          Vec3(gt, gt, gz), pushing ? c.stiffness * depth - c.damping * vz : 0.0};
}

// servo.servo_torques: the explicit torque and the implicit velocity gain of one joint.
inline void servo(const Servo &p, double h, double target, double x, double qd, double &tau, double &gain) {
  const double command = p.position_gain * (target - x);
  const bool saturated = std::abs(command) > p.max_velocity;
  gain = saturated ? p.velocity_gain : p.velocity_gain * (1.0 + h * p.position_gain);
  tau = saturated ? p.velocity_gain * (std::clamp(command, -p.max_velocity, p.max_velocity) - qd)
                  : p.velocity_gain * p.position_gain * (target - x) - gain * qd;
}

// servo.stop_torques: the penalty torque of a joint's stops and its implicit gain.
inline void stop(const Servo &p, double h, double x, double qd, double lower, double upper, double &tau,
                 double &gain) {
  const double beyond = std::min(x - lower, 0.0) + std::max(x - upper, 0.0);
  gain = beyond != 0.0 ? p.stop_damping + h * p.stop_stiffness : 0.0;
  tau = -p.stop_stiffness * beyond - gain * qd;
}

// servo.end_torques: the torque at the end of the substep for a joint velocity change dqd,
// within the torque limit, and its derivative in dqd negated (the curvature of its potential).
// Its piece: 0 within the limit, 1 at +effort, 2 at -effort.
struct EndTorque {
  double torque, curvature;
  char piece;
};
inline EndTorque end_torque(double tau, double gain, double effort, double dqd) {
  const double predicted = tau - gain * dqd;
  const char piece = predicted > effort ? 1 : predicted < -effort ? 2 : 0;
  return {std::min(std::max(predicted, -effort), effort), piece ? 0.0 : gain, piece};
}
// The same law continued from a given piece (the quadratic, or linear, potential of that piece).
inline EndTorque on_piece(double tau, double gain, double effort, double dqd, char piece) {
  return {piece == 0 ? tau - gain * dqd : piece == 1 ? effort : -effort, piece ? 0.0 : gain, piece};
}

// contact.end_contact: the force at the end of the substep for a point velocity change du:
// normal max(0, f_z - g_z du_z), tangential f_t - g_t du_t projected onto the disc of radius
// mu fn; its Jacobian in du negated (the Hessian of its convex potential); whether it slips.
struct EndContact {
  Vec3 force;
  Eigen::Matrix3d stiffness;
  bool slipping;
};
inline EndContact end_contact(const Contact &c, const Vec3 &force, const Vec3 &gain, double fn, const Vec3 &du) {
  const double gt = gain.x(), gz = gain.z();
  const double pz = force.z() - gz * du.z();
  const Eigen::Vector2d pt = force.head<2>() - gain.head<2>().cwiseProduct(du.head<2>());
  const double size = std::sqrt(std::max(pt.x() * pt.x() + pt.y() * pt.y(), std::numeric_limits<double>::min()));
  const double radius = c.friction * fn;
  const bool slipping = size > radius;
  const double scale = slipping ? radius / size : 1.0;
  const Eigen::Vector2d n = pt / size;
  EndContact out;
  out.force << scale * pt.x(), scale * pt.y(), std::max(pz, 0.0);
  out.stiffness.setZero();
  out.stiffness.topLeftCorner<2, 2>() =
      (gt * scale) * (Eigen::Matrix2d::Identity() - (slipping ? 1.0 : 0.0) * n * n.transpose());
  out.stiffness(2, 2) = pz > 0.0 ? gz : 0.0;
  out.slipping = slipping && gt > 0.0;
  return out;
}
}  // namespace laws

template <typename T>
static void check(const Array<T> &a, std::vector<size_t> shape, const char *name) {
  bool ok = a.ndim() == shape.size();
  for (size_t i = 0; ok && i < shape.size(); ++i) ok = a.shape(i) == shape[i];
  if (!ok) throw std::invalid_argument(std::string(name) + " has the wrong shape");
}

// Per-robot state of one call, as views into the caller's arrays.
struct RobotState {
  double *q, *v, *anchor, *base_force, *last_force;
  bool *touching;
  const double *target;
};

// Scratch space of one thread.
struct Workspace {
  pin::Data data;
  Vec rhs0, rhs, a, v_next, x, tau, servo_gain, lx, d, dqd, dqd_d, guess_error;
  Mat lhs0;
  Mat joint_jac, frame_jac;  // (6, nv)
  Mat foot_rows;             // (3 n_feet, nv): the feet's linear Jacobians, full width
  std::vector<Mat> point_jac;                      // per point, on its own dofs only (cols_)
  std::vector<size_t> active;                      // the points reaching the ground this substep
  std::vector<Vec3> pos;                           // per point
  // per active point of a substep: velocity, start-of-substep law, velocity change and its step
  std::vector<Vec3> vel, force, gain, du, du_d;
  std::vector<double> fn;
  std::vector<char> pieces, landed;
  std::vector<char> inside;         // per point: in the solve this substep
  std::vector<char> torque_pieces;  // per joint: its piece at the last substep's end (0 at a frame's start)
  Eigen::Matrix<double, 3, Eigen::Dynamic> stiff_jac;  // a point's law stiffness times its Jacobian
  // substeps stepped, Newton solves, slope evaluations, spheres that entered after a solve:
  // counted here, summed into the model's
  std::array<long long, 4> counts{};
  explicit Workspace(const pin::Model &model) : data(model) {}
};

class NativeModel {
 public:
  NativeModel(const std::string &serialized, std::vector<Index> point_joint, std::vector<double> point_offset,
              std::vector<double> point_radius, std::vector<Index> foot_frames, std::vector<Index> q_index, std::vector<Index> v_index, std::vector<double> lower,
              std::vector<double> upper, std::vector<double> effort, std::vector<double> contact,
              std::vector<double> servo, int iterations, int line_search, double tolerance, double secant_slack,
              int refine, double suspect_speed, double suspect_depth)
      : joint_(std::move(point_joint)), radius_(std::move(point_radius)), feet_(std::move(foot_frames)), n_feet_(static_cast<int>(feet_.size())), q_index_(std::move(q_index)),
        v_index_(std::move(v_index)), lower_(std::move(lower)), upper_(std::move(upper)),
        effort_(std::move(effort)), iterations_(iterations), line_search_(line_search), tolerance_(tolerance),
        secant_slack_(secant_slack), refine_(refine),
        suspect_speed_(suspect_speed), suspect_depth_(suspect_depth) {
    model_.loadFromString(serialized);
    const Index nj = static_cast<Index>(q_index_.size());
    if (contact.size() != 5 || servo.size() != 5) throw std::invalid_argument("contact and servo take 5 numbers each");
    const size_t P = joint_.size();
    if (radius_.size() != P || point_offset.size() != 3 * P) throw std::invalid_argument("one offset and radius per point");
    if (feet_.size() > P) throw std::invalid_argument("more foot frames than points");
    for (size_t i = 0; i < feet_.size(); ++i)
      if (feet_[i] < 0 || feet_[i] >= static_cast<Index>(model_.nframes) || model_.frames[feet_[i]].parentJoint != joint_[i])
        throw std::invalid_argument("foot frame out of range or not on its point's joint");
    for (size_t i = 0; i < P; ++i) offset_.emplace_back(point_offset[3 * i], point_offset[3 * i + 1], point_offset[3 * i + 2]);
    if (static_cast<Index>(v_index_.size()) != nj || static_cast<Index>(lower_.size()) != nj ||
        static_cast<Index>(upper_.size()) != nj || static_cast<Index>(effort_.size()) != nj)
      throw std::invalid_argument("joint arrays differ in length");
    if (iterations_ < 1 || line_search_ < 1 || refine_ < 1)
      throw std::invalid_argument("iterations, line_search and refine must be >= 1");
    for (Index j : joint_) {
      if (j < 1 || j >= static_cast<Index>(model_.njoints)) throw std::invalid_argument("point joint out of range");
      // A point's Jacobian is non-zero only on the dofs of the joints that support it (the base
      // and its leg): J^T G J is added on those alone, which keeps M's tree sparsity.
      std::vector<Index> cols;
      for (auto joint : model_.supports[j])
        if (joint > 0)  // joint 0 is the universe, with no dofs of the robot
          for (int k = 0; k < model_.joints[joint].nv(); ++k) cols.push_back(model_.joints[joint].idx_v() + k);
      std::sort(cols.begin(), cols.end());  // ascending: the solve adds to M's upper triangle
      cols_.push_back(cols);
    }
    for (Index i = 0; i < nj; ++i)
      if (q_index_[i] < 7 || q_index_[i] >= model_.nq || v_index_[i] < 6 || v_index_[i] >= model_.nv)
        throw std::invalid_argument("joint index out of range");
    contact_ = {contact[0], contact[1], contact[2], contact[3], contact[4]};
    servo_ = {servo[0], servo[1], servo[2], servo[3], servo[4]};
  }

  int nq() const { return model_.nq; }
  int nv() const { return model_.nv; }
  int n_feet() const { return n_feet_; }
  int n_points() const { return static_cast<int>(joint_.size()); }
  int n_joints() const { return static_cast<int>(q_index_.size()); }

  // Work done since the last call, summed over robots: substeps, Newton solves, slope evaluations,
  // spheres that entered the solve after a solve (the speculative broadphase missed them).
  std::vector<long long> take_counts() {
    std::lock_guard<std::mutex> lock(mutex_);
    std::vector<long long> out(counts_.begin(), counts_.end());
    counts_.fill(0);
    return out;
  }

  // One control frame for every robot, in place. min_normal (B,) gets each robot's smallest
  // end-of-substep normal force over the frame's substeps; refined (B,) whether it was redone;
  // feet (B, n_feet, 3) the foot spheres' centres at the frame's end (NaN where q is not finite).
  void step(Array<double> q, Array<double> v, Array<double> anchor, Array<bool> touching,
            Array<double> base_force, Array<double> last_force, Array<double> targets, int substeps,
            double h, int threads, Array<double> min_normal, Array<bool> refined, Array<double> feet) {
    const size_t B = q.shape(0), F = joint_.size(), nj = q_index_.size();
    check(q, {B, size_t(model_.nq)}, "q");
    check(v, {B, size_t(model_.nv)}, "v");
    check(anchor, {B, F, 2}, "anchor");
    check(touching, {B, F}, "touching");
    check(base_force, {B, 3}, "base_force");
    check(last_force, {B, F, 3}, "last_force");
    check(targets, {B, nj}, "targets");
    check(min_normal, {B}, "min_normal");
    check(refined, {B}, "refined");
    check(feet, {B, size_t(n_feet_), 3}, "feet");
    if (substeps < 1 || !(h > 0) || !std::isfinite(h)) throw std::invalid_argument("substeps >= 1 and h > 0 needed");
    for (size_t i = 0; i < B * nj; ++i)
      if (!std::isfinite(targets.data()[i])) throw std::invalid_argument("targets contain NaN or infinite values");
    const int T = std::max(1, std::min<int>(threads, static_cast<int>(B)));
    auto run = [&](size_t begin, size_t end) {
      auto ws = acquire();
      for (size_t b = begin; b < end; ++b) {
        RobotState s{q.data() + b * model_.nq, v.data() + b * model_.nv, anchor.data() + b * F * 2,
                     base_force.data() + b * 3, last_force.data() + b * F * 3, touching.data() + b * F,
                     targets.data() + b * nj};
        frame(*ws, s, substeps, h, min_normal.data()[b], refined.data()[b], feet.data() + b * n_feet_ * 3);
      }
      release(std::move(ws));
    };
    nb::gil_scoped_release unlocked;
    if (T == 1) {
      run(0, B);
      return;
    }
    std::vector<std::thread> pool;
    for (int t = 0; t < T; ++t) pool.emplace_back(run, B * t / T, B * (t + 1) / T);
    for (auto &thread : pool) thread.join();
  }

  // Sphere centres (B, n, 3) of the first n points (n = n_feet: the feet) for q (B, nq).
  void point_positions(Array<double> q, Array<double> out) {
    const size_t B = q.shape(0), F = out.ndim() == 3 ? out.shape(1) : 0;
    check(q, {B, size_t(model_.nq)}, "q");
    check(out, {B, F, 3}, "out");
    if (F > joint_.size()) throw std::invalid_argument("out has more points than the model");
    auto ws = acquire();
    for (size_t b = 0; b < B; ++b) {
      pin::framesForwardKinematics(model_, ws->data, Eigen::Map<const Vec>(q.data() + b * model_.nq, model_.nq));
      for (size_t i = 0; i < F; ++i)
        Eigen::Map<Vec3>(out.data() + (b * F + i) * 3) = static_cast<int>(i) < n_feet_
            ? ws->data.oMf[feet_[i]].translation() : ws->data.oMi[joint_[i]].act(offset_[i]);
    }
    release(std::move(ws));
  }

  // Free dynamics by Pinocchio's ABA, tau over all dofs: out (B, nv).
  void accelerations(Array<double> q, Array<double> v, Array<double> tau, Array<double> out) {
    const size_t B = q.shape(0), nq = model_.nq, nv = model_.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(tau, {B, nv}, "tau");
    check(out, {B, nv}, "out");
    auto ws = acquire();
    for (size_t b = 0; b < B; ++b)
      Eigen::Map<Vec>(out.data() + b * nv, nv) =
          pin::aba(model_, ws->data, Eigen::Map<const Vec>(q.data() + b * nq, nq),
                   Eigen::Map<const Vec>(v.data() + b * nv, nv), Eigen::Map<const Vec>(tau.data() + b * nv, nv));
    release(std::move(ws));
  }

 private:
  std::unique_ptr<Workspace> acquire() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (!spare_.empty()) {
        auto ws = std::move(spare_.back());
        spare_.pop_back();
        return ws;
      }
    }
    auto ws = std::make_unique<Workspace>(model_);
    const Index nv = model_.nv, F = static_cast<Index>(joint_.size());
    ws->joint_jac.setZero(6, nv);
    ws->frame_jac.setZero(6, nv);
    ws->foot_rows.setZero(3 * n_feet_, nv);
    ws->pos.resize(F);
    ws->active.reserve(F);
    for (Index i = 0; i < F; ++i) {
      const Index n = static_cast<Index>(cols_[i].size());
      ws->point_jac.emplace_back(3, n);
    }
    return ws;
  }
  void release(std::unique_ptr<Workspace> ws) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (size_t i = 0; i < counts_.size(); ++i) counts_[i] += ws->counts[i];
    ws->counts.fill(0);
    spare_.push_back(std::move(ws));
  }

  bool sane(const RobotState &s) const {
    for (Index i = 0; i < model_.nq; ++i)
      if (!std::isfinite(s.q[i])) return false;
    for (Index i = 0; i < model_.nv; ++i)
      if (!(std::abs(s.v[i]) < suspect_speed_)) return false;
    return true;
  }

  // A frame; a robot whose state runs away within it (faster than suspect_speed) or whose
  // contact sphere ends a substep deeper than suspect_depth in the ground (a fast foot that
  // the start-of-substep contact test saw above it) redoes it from its start with substeps
  // refine times finer. A state that still runs away is left
  // as it is for the Python side to raise.
  void frame(Workspace &ws, RobotState &s, int substeps, double h, double &min_normal, bool &refined,
             double *feet) const {
    const size_t F = joint_.size();
    std::vector<double> start(s.q, s.q + model_.nq), start_v(s.v, s.v + model_.nv),
        start_anchor(s.anchor, s.anchor + 2 * F);
    std::vector<char> start_touching(s.touching, s.touching + F);
    min_normal = std::numeric_limits<double>::infinity();
    ws.torque_pieces.assign(q_index_.size(), 0);
    double deepest = 0.0, start_depth = 0.0;  // the frame's start was the last frame's end, checked then
    for (int k = 0; k < substeps; ++k) substep(ws, s, h, min_normal, k == 0 ? start_depth : deepest);
    refined = false;
    if (sane(s) && !(std::max(deepest, end_points(ws, s, feet)) > suspect_depth_)) return;
    std::copy(start.begin(), start.end(), s.q);
    std::copy(start_v.begin(), start_v.end(), s.v);
    std::copy(start_anchor.begin(), start_anchor.end(), s.anchor);
    for (size_t i = 0; i < F; ++i) s.touching[i] = start_touching[i];
    refined = true;
    min_normal = std::numeric_limits<double>::infinity();
    ws.torque_pieces.assign(q_index_.size(), 0);
    for (int k = 0; k < substeps * refine_; ++k) substep(ws, s, h / refine_, min_normal, start_depth);
    if (std::all_of(s.q, s.q + model_.nq, [](double x) { return std::isfinite(x); })) end_points(ws, s, feet);
    else std::fill(feet, feet + 3 * n_feet_, std::numeric_limits<double>::quiet_NaN());
  }

  // The frame's end, by one forward kinematics: how deep the deepest contact sphere reaches into
  // the ground in state s (m; < 0: none touches), and the feet's centres, written to feet
  // (n_feet x 3; the same arithmetic as point_positions, so the trial loop reads them from here).
  double end_points(Workspace &ws, const RobotState &s, double *feet) const {
    pin::forwardKinematics(model_, ws.data, Eigen::Map<const Vec>(s.q, model_.nq));
    double deepest = -std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < joint_.size(); ++i) {
      const bool foot = static_cast<int>(i) < n_feet_;
      const Vec3 p = foot ? pin::updateFramePlacement(model_, ws.data, feet_[i]).translation()
                          : ws.data.oMi[joint_[i]].act(offset_[i]);
      if (foot) Eigen::Map<Vec3>(feet + 3 * i) = p;
      deepest = std::max(deepest, radius_[i] - p.z());
    }
    return deepest;
  }

  // The velocity of the point's sphere centre: sum over its dofs of its Jacobian's columns.
  Vec3 point_velocity(const Workspace &ws, size_t i, const Vec &v) const {
    if (static_cast<int>(i) < n_feet_) return ws.foot_rows.middleRows<3>(3 * i) * v;
    Vec3 out = Vec3::Zero();
    for (size_t k = 0; k < cols_[i].size(); ++k) out += ws.point_jac[i].col(k) * v[cols_[i][k]];
    return out;
  }

  // The world velocity's z of point i's sphere centre for the joint velocities data.v holds
  // (the broadphase's test only: the law takes the Jacobian's, which differs by rounding).
  double point_vz(const pin::Data &data, size_t i) const {
    const pin::Motion &m = data.v[joint_[i]];
    return data.oMi[joint_[i]].rotation().row(2).dot(m.linear() + m.angular().cross(offset_[i]));
  }

  void substep(Workspace &ws, RobotState &s, double h, double &min_normal, double &deepest) const {
    const Index nq = model_.nq, nv = model_.nv;
    const size_t P = joint_.size(), nj = q_index_.size();
    const Contact &c = contact_;
    const Servo &p = servo_;
    pin::Data &data = ws.data;
    Eigen::Map<Vec> q(s.q, nq), v(s.v, nv);
    Eigen::Map<const Vec> vc(s.v, nv);

    pin::nonLinearEffects(model_, data, q, v);  // and the joints' velocities data.v
    pin::crba(model_, data, q);
    pin::computeJointJacobians(model_, data, q);  // and the joint placements data.oMi
    data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();

    // Broadphase (speculative): a sphere enters the solve if it reaches below the ground at the
    // substep's start or its velocity there would carry it below within the substep; after the
    // solve, one that the solved velocity carries below enters too and the solve goes on
    // (below). The others have no force in this law at the solution: they are exactly absent.
    auto &active = ws.active;
    active.clear();
    ws.inside.assign(P, 0);
    for (size_t i = 0; i < P; ++i) {
      if (static_cast<int>(i) < n_feet_) {  // the feet by their frames (as foot_positions reads them)
        pin::updateFramePlacement(model_, data, feet_[i]);
        ws.pos[i] = data.oMf[feet_[i]].translation();
      } else {
        ws.pos[i] = data.oMi[joint_[i]].act(offset_[i]);
      }
      const double depth = radius_[i] - ws.pos[i].z();
      deepest = std::max(deepest, depth);
      if (depth > 0.0 || depth - h * point_vz(data, i) > 0.0) active.push_back(i), ws.inside[i] = 1;
    }
    ++ws.counts[0];
    auto &vel = ws.vel, &force = ws.force, &gain = ws.gain, &du = ws.du, &du_d = ws.du_d;
    auto &fn = ws.fn;
    vel.clear(), force.clear(), gain.clear(), du.clear(), du_d.clear(), fn.clear();
    Index last_joint = -1;
    // Point i's Jacobian (ws.point_jac, for feet also ws.foot_rows), its velocity and its
    // start-of-substep law (contact.contact_forces: every pushing point assumed to stick);
    // x: the velocity change so far (its du).
    auto enter = [&](size_t i, const Vec &x) {
      if (static_cast<int>(i) < n_feet_) {
        ws.frame_jac.setZero();
        pin::getFrameJacobian(model_, data, feet_[i], pin::LOCAL_WORLD_ALIGNED, ws.frame_jac);
        ws.foot_rows.middleRows<3>(3 * i) = ws.frame_jac.topRows<3>();
        for (size_t a = 0; a < cols_[i].size(); ++a) ws.point_jac[i].col(a) = ws.foot_rows.block<3, 1>(3 * i, cols_[i][a]);
      } else {
        if (joint_[i] != last_joint) {  // points of one link come in a row: one joint Jacobian
          ws.joint_jac.setZero();
          pin::getJointJacobian(model_, data, joint_[i], pin::LOCAL_WORLD_ALIGNED, ws.joint_jac);
          last_joint = joint_[i];
        }
        // linear velocity of the point: v_origin + w x r, r from the joint origin (world axes)
        const Vec3 r = ws.pos[i] - data.oMi[joint_[i]].translation();
        for (size_t a = 0; a < cols_[i].size(); ++a) {
          const Index d = cols_[i][a];
          ws.point_jac[i].col(a) = ws.joint_jac.block<3, 1>(0, d) + ws.joint_jac.block<3, 1>(3, d).cross(r);
        }
      }
      vel.push_back(point_velocity(ws, i, v));
      const Vec3 &pos = ws.pos[i];
      const double depth = radius_[i] - pos.z();
      if (depth > 0.0) {
        if (!s.touching[i]) {
          s.anchor[2 * i] = pos.x();
          s.anchor[2 * i + 1] = pos.y();
        }
        s.touching[i] = true;
      } else {
        s.touching[i] = false;
      }
      const laws::ContactForce law = laws::contact(c, h, pos, vel.back(), depth, s.anchor[2 * i], s.anchor[2 * i + 1]);
      force.push_back(law.force);
      gain.push_back(law.gain);
      fn.push_back(law.fn);
      du.push_back(point_velocity(ws, i, x));
      du_d.emplace_back();
    };
    ws.x.setZero(nv);
    for (size_t i : active) enter(i, ws.x);

    // servo.servo_torques and servo.stop_torques
    ws.tau.resize(nj);
    ws.servo_gain.resize(nj);
    ws.rhs0 = -data.nle;
    ws.rhs0.head<3>() += data.oMi[1].rotation().transpose() * Eigen::Map<const Vec3>(s.base_force);
    ws.lhs0 = data.M;
    for (size_t j = 0; j < nj; ++j) {
      const double x = q[q_index_[j]], qd = v[v_index_[j]];
      laws::servo(p, h, s.target[j], x, qd, ws.tau[j], ws.servo_gain[j]);
      double stop_tau, stop_gain;
      laws::stop(p, h, x, qd, lower_[j], upper_[j], stop_tau, stop_gain);
      ws.rhs0[v_index_[j]] += stop_tau;
      ws.lhs0(v_index_[j], v_index_[j]) += h * stop_gain;
    }

    // The end-of-substep forces and torques are minus the gradients of convex potentials, so
    // the velocity change x = v_next - v minimises phi(x) = x' lhs0 x / 2h - rhs0' x + the
    // potentials (contact.py): Newton's method, each step to the minimum of phi along it (as
    // torch_backend.substep, which always does every iteration; here it stops once a step is
    // below tolerance_ or solves phi exactly, below).
    Vec &dqd = ws.dqd, &dqd_d = ws.dqd_d, &lx = ws.lx, &d = ws.d, &guess_error = ws.guess_error;
    dqd.setZero(nj), dqd_d.resize(nj), guess_error.resize(nj);
    // Which piece of each law a point or joint is on (normal pushing, slipping; torque's),
    // and whether any is curved (a slip force of positive size turns with the velocity): where
    // a full Newton step lands on the pieces it was built on and none is curved, the objective
    // there is the quadratic that step minimised, and it is the answer (no solve to confirm it).
    std::vector<char> &pieces = ws.pieces, &landed = ws.landed;
    auto piece_of = [](const laws::EndContact &end) {
      return static_cast<char>((end.stiffness(2, 2) > 0.0) | (end.slipping << 1));
    };
    auto curved_slip = [](const laws::EndContact &end) { return end.slipping && end.force.head<2>().squaredNorm() > 0.0; };
    // first: the solve's first round, whose first step continues each servo torque from its
    // piece at the last substep's end; a later round (points entered) goes on from its x.
    auto newton = [&](bool first) {
      const size_t F = active.size();
      pieces.resize(F + nj), landed.resize(F + nj);
      for (int it = 0; it < iterations_; ++it) {
        // phi's Hessian times h, assembled in data.M for Pinocchio's tree-sparse LDL^T (which reads
        // its upper triangle): the added terms touch only the base and each point's own chain, so
        // M's sparsity holds.
        data.M = ws.lhs0;
        lx.noalias() = ws.lhs0 * ws.x;
        ws.rhs = lx / h - ws.rhs0;  // phi's gradient, completed below
        bool curved = false, guessed = false;
        for (size_t k = 0; k < F; ++k) {
          const size_t i = active[k];
          const laws::EndContact end = laws::end_contact(c, force[k], gain[k], fn[k], du[k]);
          pieces[k] = piece_of(end);
          curved |= curved_slip(end);
          const auto &cols = cols_[i];
          const auto &J = ws.point_jac[i];
          ws.stiff_jac.noalias() = h * end.stiffness * J;
          for (size_t a2 = 0; a2 < cols.size(); ++a2) {
            ws.rhs[cols[a2]] -= J.col(a2).dot(end.force);
            for (size_t b2 = a2; b2 < cols.size(); ++b2)  // cols ascend: the upper triangle
              data.M(cols[a2], cols[b2]) += J.col(a2).dot(ws.stiff_jac.col(b2));
          }
        }
        for (size_t j = 0; j < nj; ++j) {
          const laws::EndTorque end = laws::end_torque(ws.tau[j], ws.servo_gain[j], effort_[j], dqd[j]);
          // The first step is built on each torque's piece at the last substep's end (within the
          // limit at a frame's start): the servos' gains are so high that the pieces at x = 0 are
          // mostly wrong, and their continuation is the quadratic model's gradient here.
          const laws::EndTorque model = first && it == 0 && ws.torque_pieces[j] != end.piece
              ? laws::on_piece(ws.tau[j], ws.servo_gain[j], effort_[j], dqd[j], ws.torque_pieces[j]) : end;
          guessed |= model.piece != end.piece;
          if (first && it == 0) guess_error[j] = model.torque - end.torque;
          pieces[F + j] = model.piece;
          ws.rhs[v_index_[j]] -= model.torque;
          data.M(v_index_[j], v_index_[j]) += h * model.curvature;
        }
        pin::cholesky::decompose(model_, data);
        ws.a = ws.rhs;
        pin::cholesky::solve(model_, data, ws.a);
        ++ws.counts[1];
        d = -h * ws.a;
        if (!guessed && d.cwiseAbs().maxCoeff() < tolerance_) break;  // converged: the torch twin's further steps are as small
        for (size_t k = 0; k < F; ++k) du_d[k] = point_velocity(ws, active[k], d);
        for (size_t j = 0; j < nj; ++j) dqd_d[j] = d[v_index_[j]];
        ws.a.noalias() = ws.lhs0 * d;
        const double xd = lx.dot(d), dd = ws.a.dot(d), rd = ws.rhs0.dot(d);
        // phi's slope along d at a step (as torch_backend._line_search, which says why)
        // (the full step's pass also notes the pieces it lands on, for the exit test below)
        auto slope_at = [&](double step, std::vector<char> *on = nullptr) {
          ++ws.counts[2];
          double slope = (xd + step * dd) / h - rd;
          for (size_t m = 0; m < F; ++m) {
            const laws::EndContact end = laws::end_contact(c, force[m], gain[m], fn[m], du[m] + step * du_d[m]);
            slope -= end.force.dot(du_d[m]);
            if (on) (*on)[m] = piece_of(end);
          }
          for (size_t j = 0; j < nj; ++j) {
            const laws::EndTorque end = laws::end_torque(ws.tau[j], ws.servo_gain[j], effort_[j], dqd[j] + step * dqd_d[j]);
            slope -= end.torque * dqd_d[j];
            if (on) (*on)[F + j] = end.piece;
          }
          return slope;
        };
        // The step (as torch_backend._line_search): 1 where phi's slope there is <= 0 (to rounding); else
        // the root of the (monotone) slope in (0, 1) by false position with the Illinois rule, to
        // a rounding of the slope's rise; 0 where d does not descend. s0 is phi's own slope at 0
        // (the first step's model may continue a torque from another piece).
        const double s0 = ws.rhs.dot(d) + (guessed ? guess_error.dot(dqd_d) : 0.0), s1 = slope_at(1.0, &landed);
        const double close = secant_slack_ * std::abs(s1 - s0);
        double alpha = s1 <= close ? 1.0 : 0.0;
        if (s1 > close && s0 < 0.0) {
          double lo = 0.0, s_lo = s0, hi = 1.0, s_hi = s1;
          int side = 0;
          alpha = -1.0;
          for (int k = 0; k < line_search_ && alpha < 0.0; ++k) {
            const double t = lo + (hi - lo) * (-s_lo) / (s_hi - s_lo);
            const double st = slope_at(t);
            if (std::abs(st) <= close) alpha = t;
            else if (st < 0.0) lo = t, s_lo = st, s_hi *= side < 0 ? 0.5 : 1.0, side = -1;
            else hi = t, s_hi = st, s_lo *= side > 0 ? 0.5 : 1.0, side = 1;
          }
          if (alpha < 0.0) alpha = lo;
        }
        ws.x += alpha * d;
        for (size_t k = 0; k < F; ++k) du[k] += alpha * du_d[k];
        for (size_t j = 0; j < nj; ++j) dqd[j] += alpha * dqd_d[j];
        if (alpha == 1.0 && !curved && landed == pieces) break;
      }
    };
    newton(true);
    // A sphere left out that the solved velocity carries below the ground (a foot the servos
    // turn down within the substep) would have a force there: it enters, and the solve goes on
    // from its answer, until none is left out that would push. The answer is then the minimum
    // over every sphere (the torch twin's, which solves over all of them).
    for (;;) {
      ws.v_next = vc + ws.x;
      pin::forwardKinematics(model_, data, q, ws.v_next);  // data.v at v_next (data.oMi unchanged)
      const size_t before = active.size();
      for (size_t i = 0; i < P; ++i)
        if (!ws.inside[i] && radius_[i] - ws.pos[i].z() - h * point_vz(data, i) > 0.0) {
          active.push_back(i), ws.inside[i] = 1;
          enter(i, ws.x);
        }
      if (active.size() == before) break;
      ws.counts[3] += static_cast<long long>(active.size() - before);
      newton(false);
    }
    const size_t F = active.size();
    for (size_t i = 0; i < P; ++i)
      if (!ws.inside[i]) {
        s.touching[i] = false;
        Eigen::Map<Vec3>(s.last_force + 3 * i).setZero();
      }
    for (size_t j = 0; j < nj; ++j)
      ws.torque_pieces[j] = laws::end_torque(ws.tau[j], ws.servo_gain[j], effort_[j], dqd[j]).piece;

    // contact.end_contact at the solution: the forces, and the slipping points' anchors dragged;
    // min_normal: the feet's normal forces (a foot left out has none)
    if (std::any_of(ws.inside.begin(), ws.inside.begin() + n_feet_, [](char in) { return !in; }))
      min_normal = std::min(min_normal, 0.0);
    for (size_t k = 0; k < F; ++k) {
      const size_t i = active[k];
      const laws::EndContact end = laws::end_contact(c, force[k], gain[k], fn[k], du[k]);
      Eigen::Map<Vec3>(s.last_force + 3 * i) = end.force;
      if (static_cast<int>(i) < n_feet_) min_normal = std::min(min_normal, end.force.z());
      if (end.slipping) {
        s.anchor[2 * i] = ws.pos[i].x() + end.force.x() / c.tangential_stiffness;
        s.anchor[2 * i + 1] = ws.pos[i].y() + end.force.y() / c.tangential_stiffness;
      }
    }
    // Semi-implicit Euler with the base's linear velocity carried in world axes (as
    // torch_rigid_body.advance, which says why): the base turns by exp3(h w_next) and the
    // joints move (pinocchio::integrate of a step without translation), the base origin moves
    // by h times its world velocity, which is then expressed in the new base frame.
    const Vec3 world = data.oMi[1].rotation() * (ws.v_next.head<3>() + h * vc.segment<3>(3).cross(vc.head<3>()));
    Vec step = h * ws.v_next;
    step.head<3>().setZero();
    pin::integrate(model_, Vec(q), step, q);
    q.head<3>() += h * world;
    const Eigen::Quaterniond turned(q[6], q[3], q[4], q[5]);
    v = ws.v_next;
    v.head<3>() = turned.toRotationMatrix().transpose() * world;
  }

  pin::Model model_;
  std::vector<Index> joint_;  // per point: the joint carrying its sphere
  std::vector<Vec3> offset_;  // its centre in that joint's frame
  std::vector<double> radius_;
  std::vector<Index> feet_;  // the first n_feet_ points are these frames
  int n_feet_;
  std::vector<Index> q_index_, v_index_;
  std::vector<std::vector<Index>> cols_;  // per point: the dofs its Jacobian touches
  std::vector<double> lower_, upper_, effort_;
  Contact contact_{};
  Servo servo_{};
  int iterations_, line_search_;
  double tolerance_, secant_slack_;
  int refine_;
  double suspect_speed_, suspect_depth_;
  mutable std::mutex mutex_;
  std::vector<std::unique_ptr<Workspace>> spare_;
  std::array<long long, 4> counts_{};
};

// The laws batched over rows (points or joints), for the parity tests: outputs are written in
// place, as by NativeModel::step.
static Contact contact_params(const std::vector<double> &c) {
  if (c.size() != 5) throw std::invalid_argument("contact takes 5 numbers");
  return {c[0], c[1], c[2], c[3], c[4]};
}
static Servo servo_params(const std::vector<double> &p) {
  if (p.size() != 5) throw std::invalid_argument("servo takes 5 numbers");
  return {p[0], p[1], p[2], p[3], p[4]};
}
static Vec3 row3(const Array<double> &a, size_t i) { return Eigen::Map<const Vec3>(a.data() + 3 * i); }

// As in a substep, for spheres in the solve: one in the ground is touching, and anchors where it
// first touched; one above it is not (its normal law speculative).
void contact_law(std::vector<double> params, double h, Array<double> pos, Array<double> vel, Array<double> radius,
                 Array<double> anchor, Array<bool> touching, Array<double> force, Array<double> gain,
                 Array<double> fn) {
  const Contact c = contact_params(params);
  const size_t N = pos.shape(0);
  for (auto [a, name] : {std::pair{&pos, "pos"}, {&vel, "vel"}, {&force, "force"}, {&gain, "gain"}}) check(*a, {N, 3}, name);
  check(anchor, {N, 2}, "anchor");
  check(radius, {N}, "radius");
  check(fn, {N}, "fn");
  check(touching, {N}, "touching");
  for (size_t i = 0; i < N; ++i) {
    const Vec3 p = row3(pos, i);
    const double depth = radius.data()[i] - p.z();
    double *anc = anchor.data() + 2 * i;
    if (depth > 0.0 && !touching.data()[i]) anc[0] = p.x(), anc[1] = p.y();
    touching.data()[i] = depth > 0.0;
    const laws::ContactForce law = laws::contact(c, h, p, row3(vel, i), depth, anc[0], anc[1]);
    Eigen::Map<Vec3>(force.data() + 3 * i) = law.force;
    Eigen::Map<Vec3>(gain.data() + 3 * i) = law.gain;
    fn.data()[i] = law.fn;
  }
}

void servo_law(std::vector<double> params, double h, Array<double> target, Array<double> q, Array<double> qd,
               Array<double> tau, Array<double> gain) {
  const Servo p = servo_params(params);
  const size_t N = q.shape(0);
  for (auto [a, name] : {std::pair{&target, "target"}, {&qd, "qd"}, {&tau, "tau"}, {&gain, "gain"}}) check(*a, {N}, name);
  for (size_t j = 0; j < N; ++j) laws::servo(p, h, target.data()[j], q.data()[j], qd.data()[j], tau.data()[j], gain.data()[j]);
}

void stop_law(std::vector<double> params, double h, Array<double> q, Array<double> qd, Array<double> lower,
              Array<double> upper, Array<double> tau, Array<double> gain) {
  const Servo p = servo_params(params);
  const size_t N = q.shape(0);
  for (auto [a, name] : {std::pair{&qd, "qd"}, {&lower, "lower"}, {&upper, "upper"}, {&tau, "tau"}, {&gain, "gain"}})
    check(*a, {N}, name);
  for (size_t j = 0; j < N; ++j)
    laws::stop(p, h, q.data()[j], qd.data()[j], lower.data()[j], upper.data()[j], tau.data()[j], gain.data()[j]);
}

void end_torque_law(Array<double> tau, Array<double> gain, Array<double> effort, Array<double> dqd,
                    Array<double> torque, Array<double> curvature) {
  const size_t N = tau.shape(0);
  for (auto [a, name] : {std::pair{&gain, "gain"}, {&effort, "effort"}, {&dqd, "dqd"}, {&torque, "torque"},
                         {&curvature, "curvature"}})
    check(*a, {N}, name);
  for (size_t j = 0; j < N; ++j) {
    const laws::EndTorque end = laws::end_torque(tau.data()[j], gain.data()[j], effort.data()[j], dqd.data()[j]);
    torque.data()[j] = end.torque, curvature.data()[j] = end.curvature;
  }
}

void end_contact_law(std::vector<double> params, Array<double> force, Array<double> gain, Array<double> fn,
                     Array<double> du, Array<double> out, Array<double> stiffness, Array<bool> slipping) {
  const Contact c = contact_params(params);
  const size_t N = force.shape(0);
  for (auto [a, name] : {std::pair{&gain, "gain"}, {&du, "du"}, {&out, "out"}}) check(*a, {N, 3}, name);
  check(fn, {N}, "fn");
  check(stiffness, {N, 3, 3}, "stiffness");
  check(slipping, {N}, "slipping");
  for (size_t i = 0; i < N; ++i) {
    const laws::EndContact end = laws::end_contact(c, row3(force, i), row3(gain, i), fn.data()[i], row3(du, i));
    Eigen::Map<Vec3>(out.data() + 3 * i) = end.force;
    Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(stiffness.data() + 9 * i) = end.stiffness;
    slipping.data()[i] = end.slipping;
  }
}

NB_MODULE(_native, m) {
  m.doc() = "Whole control frames of B legged robots on Pinocchio's C++ API (dynamics.native_backend).";
  m.attr("pinocchio_version") = PINOCCHIO_VERSION;
  nb::class_<NativeModel>(m, "NativeModel")
      .def(nb::init<const std::string &, std::vector<Index>, std::vector<double>, std::vector<double>, std::vector<Index>,
                    std::vector<Index>, std::vector<Index>, std::vector<double>, std::vector<double>,
                    std::vector<double>, std::vector<double>, std::vector<double>, int, int, double, double, int,
                    double, double>(),
           nb::arg("serialized"), nb::arg("point_joint"), nb::arg("point_offset"), nb::arg("point_radius"),
           nb::arg("foot_frames"), nb::arg("q_index"),
           nb::arg("v_index"), nb::arg("lower"), nb::arg("upper"), nb::arg("effort"), nb::arg("contact"),
           nb::arg("servo"), nb::arg("iterations"), nb::arg("line_search"), nb::arg("tolerance"),
           nb::arg("secant_slack"), nb::arg("refine"),
           nb::arg("suspect_speed"), nb::arg("suspect_depth"))
      .def_prop_ro("nq", &NativeModel::nq)
      .def_prop_ro("nv", &NativeModel::nv)
      .def_prop_ro("n_feet", &NativeModel::n_feet)
      .def_prop_ro("n_points", &NativeModel::n_points)
      .def_prop_ro("n_joints", &NativeModel::n_joints)
      .def("take_counts", &NativeModel::take_counts)
      .def("step", &NativeModel::step, nb::arg("q"), nb::arg("v"), nb::arg("anchor"), nb::arg("touching"),
           nb::arg("base_force"), nb::arg("last_force"), nb::arg("targets"), nb::arg("substeps"), nb::arg("h"),
           nb::arg("threads"), nb::arg("min_normal"), nb::arg("refined"), nb::arg("feet"))
      .def("point_positions", &NativeModel::point_positions, nb::arg("q"), nb::arg("out"))
      .def("accelerations", &NativeModel::accelerations, nb::arg("q"), nb::arg("v"), nb::arg("tau"),
           nb::arg("out"));
  m.def("contact_law", &contact_law, nb::arg("contact"), nb::arg("h"), nb::arg("pos"), nb::arg("vel"),
        nb::arg("radius"), nb::arg("anchor"), nb::arg("touching"), nb::arg("force"), nb::arg("gain"), nb::arg("fn"));
  m.def("servo_law", &servo_law, nb::arg("servo"), nb::arg("h"), nb::arg("target"), nb::arg("q"), nb::arg("qd"),
        nb::arg("tau"), nb::arg("gain"));
  m.def("stop_law", &stop_law, nb::arg("servo"), nb::arg("h"), nb::arg("q"), nb::arg("qd"), nb::arg("lower"),
        nb::arg("upper"), nb::arg("tau"), nb::arg("gain"));
  m.def("end_torque_law", &end_torque_law, nb::arg("tau"), nb::arg("gain"), nb::arg("effort"), nb::arg("dqd"),
        nb::arg("torque"), nb::arg("curvature"));
  m.def("end_contact_law", &end_contact_law, nb::arg("contact"), nb::arg("force"), nb::arg("gain"), nb::arg("fn"),
        nb::arg("du"), nb::arg("out"), nb::arg("stiffness"), nb::arg("slipping"));
}
