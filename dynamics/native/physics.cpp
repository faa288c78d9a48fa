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
// exactly absent, and the solve's answer is the one over every sphere (the torch twin's, which
// solves over the spheres of largest reach and widens where one left out would push).
//
// Layout (as MJX and Pinocchio lay out theirs): a constant Model (the robot, its contact spheres
// and joints, and named parameter sets), a Workspace per thread that the stages write into, and
// the substep as a sequence of free functions over the two (namespace stage): kinematics,
// broadphase, enter (a sphere's Jacobian and start-of-substep law), joint_terms, newton
// (assemble, line_search), admit (the spheres the solved velocity carries in), finish, advance.
// The module exports each stage so that tests/test_law_parity.py holds it against its torch twin.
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
#include <nanobind/stl/function.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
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
using VecMap = Eigen::Map<Vec>;

template <typename T> using Array = nb::ndarray<T, nb::numpy, nb::c_contig, nb::device::cpu>;

// The named parameter sets (dynamics.contact.ContactParams, dynamics.servo.ServoParams and the
// solver's and the runaway guard's constants of dynamics/state.py); native_backend builds them.
struct ContactParams {
  double stiffness, damping, tangential_stiffness, tangential_damping, friction;
};
struct ServoParams {
  double position_gain, velocity_gain, max_velocity, stop_stiffness, stop_damping;
};
struct SolverParams {
  int iterations, line_search;  // Newton steps at most; false-position tries per step at most
  double tolerance, secant_slack;
};
struct GuardParams {
  int refine;  // a frame that runs away is redone with substeps this many times finer
  double suspect_speed, suspect_depth;
};
// The contact spheres (dynamics.collision.ContactPoints): per point its joint, its centre in that
// joint's frame (3 numbers each) and radius; the first foot_frames.size() points are the feet,
// whose centres are these frames.
struct PointSpec {
  std::vector<Index> joint;
  std::vector<double> offset, radius;
  std::vector<Index> foot_frames;
};
// The actuated joints: their places in q and v, stops and torque limits.
struct JointSpec {
  std::vector<Index> q_index, v_index;
  std::vector<double> lower, upper, effort;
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
inline ContactForce contact(const ContactParams &c, double h, const Vec3 &pos, const Vec3 &vel, double depth,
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
inline void servo(const ServoParams &p, double h, double target, double x, double qd, double &tau, double &gain) {
  const double command = p.position_gain * (target - x);
  const bool saturated = std::abs(command) > p.max_velocity;
  gain = saturated ? p.velocity_gain : p.velocity_gain * (1.0 + h * p.position_gain);
  tau = saturated ? p.velocity_gain * (std::clamp(command, -p.max_velocity, p.max_velocity) - qd)
                  : p.velocity_gain * p.position_gain * (target - x) - gain * qd;
}

// servo.stop_torques: the penalty torque of a joint's stops and its implicit gain.
inline void stop(const ServoParams &p, double h, double x, double qd, double lower, double upper, double &tau,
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
inline EndContact end_contact(const ContactParams &c, const Vec3 &force, const Vec3 &gain, double fn, const Vec3 &du) {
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

// The constant model of one robot: Pinocchio's, its contact spheres, its actuated joints and
// the parameter sets. Built once (make_model checks it); the stages only read it.
struct Model {
  pin::Model pin;
  std::vector<Index> joint;   // per point: the joint carrying its sphere
  std::vector<Vec3> offset;   // its centre in that joint's frame
  std::vector<double> radius;
  std::vector<Index> feet;    // the first n_feet points are these frames
  int n_feet = 0;
  std::vector<std::vector<Index>> cols;  // per point: the dofs its Jacobian touches
  std::vector<Index> q_index, v_index;
  std::vector<double> lower, upper, effort;
  ContactParams contact{};
  ServoParams servo{};
  SolverParams solver{};
  GuardParams guard{};
  size_t n_points() const { return joint.size(); }
  size_t n_joints() const { return q_index.size(); }
};

static Model make_model(const std::string &serialized, PointSpec points, JointSpec joints,
                        const ContactParams &contact, const ServoParams &servo, const SolverParams &solver,
                        const GuardParams &guard) {
  Model m;
  m.pin.loadFromString(serialized);
  m.joint = std::move(points.joint), m.radius = std::move(points.radius), m.feet = std::move(points.foot_frames);
  m.n_feet = static_cast<int>(m.feet.size());
  m.q_index = std::move(joints.q_index), m.v_index = std::move(joints.v_index);
  m.lower = std::move(joints.lower), m.upper = std::move(joints.upper), m.effort = std::move(joints.effort);
  m.contact = contact, m.servo = servo, m.solver = solver, m.guard = guard;
  const Index nj = static_cast<Index>(m.q_index.size());
  const size_t P = m.joint.size();
  if (m.radius.size() != P || points.offset.size() != 3 * P) throw std::invalid_argument("one offset and radius per point");
  if (m.feet.size() > P) throw std::invalid_argument("more foot frames than points");
  for (size_t i = 0; i < m.feet.size(); ++i)
    if (m.feet[i] < 0 || m.feet[i] >= static_cast<Index>(m.pin.nframes) || m.pin.frames[m.feet[i]].parentJoint != m.joint[i])
      throw std::invalid_argument("foot frame out of range or not on its point's joint");
  for (size_t i = 0; i < P; ++i) m.offset.emplace_back(points.offset[3 * i], points.offset[3 * i + 1], points.offset[3 * i + 2]);
  if (static_cast<Index>(m.v_index.size()) != nj || static_cast<Index>(m.lower.size()) != nj ||
      static_cast<Index>(m.upper.size()) != nj || static_cast<Index>(m.effort.size()) != nj)
    throw std::invalid_argument("joint arrays differ in length");
  if (solver.iterations < 1 || solver.line_search < 1 || guard.refine < 1)
    throw std::invalid_argument("iterations, line_search and refine must be >= 1");
  for (Index j : m.joint) {
    if (j < 1 || j >= static_cast<Index>(m.pin.njoints)) throw std::invalid_argument("point joint out of range");
    // A point's Jacobian is non-zero only on the dofs of the joints that support it (the base
    // and its leg): J^T G J is added on those alone, which keeps M's tree sparsity.
    std::vector<Index> cols;
    for (auto joint : m.pin.supports[j])
      if (joint > 0)  // joint 0 is the universe, with no dofs of the robot
        for (int k = 0; k < m.pin.joints[joint].nv(); ++k) cols.push_back(m.pin.joints[joint].idx_v() + k);
    std::sort(cols.begin(), cols.end());  // ascending: the solve adds to M's upper triangle
    m.cols.push_back(cols);
  }
  for (Index i = 0; i < nj; ++i)
    if (m.q_index[i] < 7 || m.q_index[i] >= m.pin.nq || m.v_index[i] < 6 || m.v_index[i] >= m.pin.nv)
      throw std::invalid_argument("joint index out of range");
  return m;
}

// Per-robot state of one call, as views into the caller's arrays.
struct RobotState {
  double *q, *v, *anchor, *base_force, *last_force;
  bool *touching;
  const double *target;
};

// Scratch space of one thread: everything a substep's stages write.
struct Workspace {
  pin::Data data;
  Vec rhs0, rhs, a, v_next, x, tau, servo_gain, lx, d, dqd, dqd_d, guess_error;
  Mat lhs0;
  Mat joint_jac, frame_jac;  // (6, nv)
  Mat foot_rows;             // (3 n_feet, nv): the feet's linear Jacobians, full width
  std::vector<Mat> point_jac;                      // per point, on its own dofs only (Model::cols)
  std::vector<size_t> active;                      // the points reaching the ground this substep
  std::vector<Vec3> pos;                           // per point
  // per active point of a substep: velocity, start-of-substep law, velocity change and its step
  std::vector<Vec3> vel, force, gain, du, du_d;
  std::vector<double> fn;
  std::vector<char> pieces, landed;
  std::vector<char> inside;         // per point: in the solve this substep
  std::vector<char> torque_pieces;  // per joint: its piece at the last substep's end (0 at a frame's start)
  Index last_joint = -1;            // the joint whose Jacobian joint_jac holds this substep
  Eigen::Matrix<double, 3, Eigen::Dynamic> stiff_jac;  // a point's law stiffness times its Jacobian
  // substeps stepped, Newton solves, slope evaluations, spheres that entered after a solve:
  // counted here, summed into the model's
  std::array<long long, 4> counts{};
  explicit Workspace(const Model &m) : data(m.pin) {
    const Index nv = m.pin.nv, F = static_cast<Index>(m.n_points());
    joint_jac.setZero(6, nv);
    frame_jac.setZero(6, nv);
    foot_rows.setZero(3 * m.n_feet, nv);
    pos.resize(F);
    active.reserve(F);
    for (Index i = 0; i < F; ++i) point_jac.emplace_back(3, static_cast<Index>(m.cols[i].size()));
  }
};

// The stages of a substep, in the order it calls them. Each reads the model and what the stages
// before it wrote into the workspace.
namespace stage {

// The velocity of the point's sphere centre: sum over its dofs of its Jacobian's columns.
inline Vec3 point_velocity(const Model &m, const Workspace &ws, size_t i, const Vec &v) {
  if (static_cast<int>(i) < m.n_feet) return ws.foot_rows.middleRows<3>(3 * i) * v;
  Vec3 out = Vec3::Zero();
  for (size_t k = 0; k < m.cols[i].size(); ++k) out += ws.point_jac[i].col(k) * v[m.cols[i][k]];
  return out;
}

// The world velocity's z of point i's sphere centre for the joint velocities data.v holds
// (the broadphase's test only: the law takes the Jacobian's, which differs by rounding).
inline double point_vz(const Model &m, const pin::Data &data, size_t i) {
  const pin::Motion &mo = data.v[m.joint[i]];
  return data.oMi[m.joint[i]].rotation().row(2).dot(mo.linear() + mo.angular().cross(m.offset[i]));
}

// The joint placements data.oMi from the placements relative to the parents data.liMi, as
// pinocchio::computeJointJacobians(model, data, q) composes them, but without its pass over the
// joints' own placements at q (their sines and cosines): nonLinearEffects has just made data.liMi
// by the same arithmetic, so the placements and the Jacobians are the same to the last bit.
void placements(const Model &m, pin::Data &data) {
  for (pin::JointIndex i = 1; i < static_cast<pin::JointIndex>(m.pin.njoints); ++i) {
    const pin::JointIndex parent = m.pin.parents[i];
    data.oMi[i] = parent > 0 ? data.oMi[parent] * data.liMi[i] : data.liMi[i];
  }
}

// The mass matrix M's upper triangle as pinocchio::crba(model, data, q) makes it (the local
// convention), but without its forward pass over the joints' own placements at q (their sines and
// cosines, data.liMi): nonLinearEffects has just made them by the same arithmetic, so M is the
// same to the last bit. Its backward, mimic and armature steps are Pinocchio's own.
void mass_matrix(const Model &m, pin::Data &data) {
  using Backward = pin::impl::CrbaLocalConventionBackwardStep<double, 0, pin::JointCollectionDefaultTpl>;
  using Mimic = pin::impl::CrbaLocalConventionMimicStep<double, 0, pin::JointCollectionDefaultTpl>;
  const auto n = static_cast<pin::JointIndex>(m.pin.njoints);
  for (pin::JointIndex i = 1; i < n; ++i) data.Ycrb[i] = m.pin.inertias[i];
  for (pin::JointIndex i = n - 1; i > 0; --i)
    Backward::run(m.pin.joints[i], data.joints[i], Backward::ArgsType(m.pin, data));
  for (size_t k = 0; k < m.pin.mimicking_joints.size(); ++k)
    Mimic::run(m.pin.joints[m.pin.mimicking_joints[k]], data.joints[m.pin.mimicking_joints[k]],
               Mimic::ArgsType(m.pin, data, k));
  data.M.diagonal() += m.pin.armature;
}

// Kinematics at the substep's start: the bias nle (and the joints' velocities data.v), the mass
// matrix M (made symmetric), the joint Jacobians and placements data.oMi.
void kinematics(const Model &m, Workspace &ws, const VecMap &q, const VecMap &v) {
  pin::Data &data = ws.data;
  pin::nonLinearEffects(m.pin, data, q, v);  // and the joints' velocities data.v, placements data.liMi
  mass_matrix(m, data);
  placements(m, data);
  pin::computeJointJacobians(m.pin, data);  // from data.oMi
  data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
}

// The joints' spatial velocities data.v at the joint velocities v, with the placements data.liMi
// of the substep's start: pinocchio::forwardKinematics(model, data, q, v)'s velocity pass alone
// (each joint's motion S v_j plus its parent's brought into its frame, summed as it sums them),
// without recomputing the placements, which the solve does not change.
void joint_velocities(const Model &m, pin::Data &data, const Vec &v) {
  for (pin::JointIndex i = 1; i < static_cast<pin::JointIndex>(m.pin.njoints); ++i) {
    const auto &joint = m.pin.joints[i];
    data.v[i] = pin::Motion(Eigen::Matrix<double, 6, 1>(data.joints[i].S().matrix() * v.segment(joint.idx_v(), joint.nv())));
    const pin::JointIndex parent = m.pin.parents[i];
    if (parent > 0) data.v[i] += data.liMi[i].actInv(data.v[parent]);
  }
}

// Broadphase (speculative): every sphere's centre (ws.pos); a sphere enters the solve (ws.active,
// ws.inside) if it reaches below the ground at the substep's start or its velocity there would
// carry it below within the substep; after the solve, one that the solved velocity carries below
// enters too and the solve goes on (admit). The others have no force in this law at the
// solution: they are exactly absent. deepest: the deepest start depth so far.
void broadphase(const Model &m, Workspace &ws, double h, double &deepest) {
  pin::Data &data = ws.data;
  const size_t P = m.n_points();
  auto &active = ws.active;
  active.clear();
  ws.inside.assign(P, 0);
  for (size_t i = 0; i < P; ++i) {
    if (static_cast<int>(i) < m.n_feet) {  // the feet by their frames (as foot_positions reads them)
      pin::updateFramePlacement(m.pin, data, m.feet[i]);
      ws.pos[i] = data.oMf[m.feet[i]].translation();
    } else {
      ws.pos[i] = data.oMi[m.joint[i]].act(m.offset[i]);
    }
    const double depth = m.radius[i] - ws.pos[i].z();
    deepest = std::max(deepest, depth);
    if (depth > 0.0 || depth - h * point_vz(m, data, i) > 0.0) active.push_back(i), ws.inside[i] = 1;
  }
  ++ws.counts[0];
}

// Clears the per-point terms of the solve: before the substep's first enter.
void begin_points(Workspace &ws) {
  ws.vel.clear(), ws.force.clear(), ws.gain.clear(), ws.du.clear(), ws.du_d.clear(), ws.fn.clear();
  ws.last_joint = -1;
}

// Point i enters the solve: its Jacobian (ws.point_jac, for feet also ws.foot_rows), its velocity
// and its start-of-substep law (contact.contact_forces: every pushing point assumed to stick;
// its touching and anchor updated in s); x: the velocity change so far (its du).
void enter(const Model &m, Workspace &ws, RobotState &s, double h, const VecMap &v, size_t i, const Vec &x) {
  pin::Data &data = ws.data;
  const auto &cols = m.cols[i];
  if (static_cast<int>(i) < m.n_feet) {
    ws.frame_jac.setZero();
    pin::getFrameJacobian(m.pin, data, m.feet[i], pin::LOCAL_WORLD_ALIGNED, ws.frame_jac);
    ws.foot_rows.middleRows<3>(3 * i) = ws.frame_jac.topRows<3>();
    for (size_t a = 0; a < cols.size(); ++a) ws.point_jac[i].col(a) = ws.foot_rows.block<3, 1>(3 * i, cols[a]);
  } else {
    if (m.joint[i] != ws.last_joint) {  // points of one link come in a row: one joint Jacobian
      ws.joint_jac.setZero();
      pin::getJointJacobian(m.pin, data, m.joint[i], pin::LOCAL_WORLD_ALIGNED, ws.joint_jac);
      ws.last_joint = m.joint[i];
    }
    // linear velocity of the point: v_origin + w x r, r from the joint origin (world axes)
    const Vec3 r = ws.pos[i] - data.oMi[m.joint[i]].translation();
    for (size_t a = 0; a < cols.size(); ++a) {
      const Index d = cols[a];
      ws.point_jac[i].col(a) = ws.joint_jac.block<3, 1>(0, d) + ws.joint_jac.block<3, 1>(3, d).cross(r);
    }
  }
  ws.vel.push_back(point_velocity(m, ws, i, v));
  const Vec3 &pos = ws.pos[i];
  const double depth = m.radius[i] - pos.z();
  if (depth > 0.0) {
    if (!s.touching[i]) {
      s.anchor[2 * i] = pos.x();
      s.anchor[2 * i + 1] = pos.y();
    }
    s.touching[i] = true;
  } else {
    s.touching[i] = false;
  }
  const laws::ContactForce law = laws::contact(m.contact, h, pos, ws.vel.back(), depth, s.anchor[2 * i], s.anchor[2 * i + 1]);
  ws.force.push_back(law.force);
  ws.gain.push_back(law.gain);
  ws.fn.push_back(law.fn);
  ws.du.push_back(point_velocity(m, ws, i, x));
  ws.du_d.emplace_back();
}

// servo.servo_torques and servo.stop_torques, and the terms of phi without contact: its
// gradient's constant -rhs0 (minus the bias, the base force, the stops' torques) and its Hessian
// lhs0 / h (M, the stops' implicit gains); ws.tau and ws.servo_gain the servos' laws.
void joint_terms(const Model &m, Workspace &ws, const RobotState &s, double h, const VecMap &q, const VecMap &v) {
  const pin::Data &data = ws.data;
  const size_t nj = m.n_joints();
  ws.tau.resize(nj);
  ws.servo_gain.resize(nj);
  ws.rhs0 = -data.nle;
  ws.rhs0.head<3>() += data.oMi[1].rotation().transpose() * Eigen::Map<const Vec3>(s.base_force);
  ws.lhs0 = data.M;
  for (size_t j = 0; j < nj; ++j) {
    const double x = q[m.q_index[j]], qd = v[m.v_index[j]];
    laws::servo(m.servo, h, s.target[j], x, qd, ws.tau[j], ws.servo_gain[j]);
    double stop_tau, stop_gain;
    laws::stop(m.servo, h, x, qd, m.lower[j], m.upper[j], stop_tau, stop_gain);
    ws.rhs0[m.v_index[j]] += stop_tau;
    ws.lhs0(m.v_index[j], m.v_index[j]) += h * stop_gain;
  }
}

// Which piece of each law a point or joint is on (normal pushing, slipping; torque's), and
// whether any is curved (a slip force of positive size turns with the velocity): where a full
// Newton step lands on the pieces it was built on and none is curved, the objective there is the
// quadratic that step minimised, and it is the answer (no solve to confirm it).
inline char piece_of(const laws::EndContact &end) {
  return static_cast<char>((end.stiffness(2, 2) > 0.0) | (end.slipping << 1));
}
inline bool curved_slip(const laws::EndContact &end) { return end.slipping && end.force.head<2>().squaredNorm() > 0.0; }

// One Newton step's system at ws.x: phi's Hessian times h, assembled in data.M for Pinocchio's
// tree-sparse LDL^T (which reads its upper triangle; the added terms touch only the base and
// each point's own chain, so M's sparsity holds), and phi's gradient in ws.rhs; the pieces it is
// built on (ws.pieces). first_step: the solve's very first step, which continues each servo
// torque from its piece at the last substep's end (ws.torque_pieces; the model's gradient's
// error on the true one in ws.guess_error). Returns whether any slip is curved and whether a
// torque was so continued off its own piece.
struct Assembly {
  bool curved, guessed;
};
Assembly assemble(const Model &m, Workspace &ws, double h, bool first_step) {
  pin::Data &data = ws.data;
  const size_t F = ws.active.size(), nj = m.n_joints();
  data.M = ws.lhs0;
  ws.lx.noalias() = ws.lhs0 * ws.x;
  ws.rhs = ws.lx / h - ws.rhs0;  // phi's gradient, completed below
  bool curved = false, guessed = false;
  for (size_t k = 0; k < F; ++k) {
    const size_t i = ws.active[k];
    const laws::EndContact end = laws::end_contact(m.contact, ws.force[k], ws.gain[k], ws.fn[k], ws.du[k]);
    ws.pieces[k] = piece_of(end);
    curved |= curved_slip(end);
    const auto &cols = m.cols[i];
    const auto &J = ws.point_jac[i];
    ws.stiff_jac.noalias() = h * end.stiffness * J;
    for (size_t a2 = 0; a2 < cols.size(); ++a2) {
      ws.rhs[cols[a2]] -= J.col(a2).dot(end.force);
      for (size_t b2 = a2; b2 < cols.size(); ++b2)  // cols ascend: the upper triangle
        data.M(cols[a2], cols[b2]) += J.col(a2).dot(ws.stiff_jac.col(b2));
    }
  }
  for (size_t j = 0; j < nj; ++j) {
    const laws::EndTorque end = laws::end_torque(ws.tau[j], ws.servo_gain[j], m.effort[j], ws.dqd[j]);
    // The first step is built on each torque's piece at the last substep's end (within the
    // limit at a frame's start): the servos' gains are so high that the pieces at x = 0 are
    // mostly wrong, and their continuation is the quadratic model's gradient here.
    const laws::EndTorque model = first_step && ws.torque_pieces[j] != end.piece
        ? laws::on_piece(ws.tau[j], ws.servo_gain[j], m.effort[j], ws.dqd[j], ws.torque_pieces[j]) : end;
    guessed |= model.piece != end.piece;
    if (first_step) ws.guess_error[j] = model.torque - end.torque;
    ws.pieces[F + j] = model.piece;
    ws.rhs[m.v_index[j]] -= model.torque;
    data.M(m.v_index[j], m.v_index[j]) += h * model.curvature;
  }
  return {curved, guessed};
}

// phi's slope along the step ws.d at x + step d (as torch_backend._line_search's slope_along):
// xd, dd, rd are x' lhs0 d, d' lhs0 d and rhs0' d; on (if given) gets the pieces it lands on.
struct Along {
  double xd, dd, rd;
};
double slope_at(const Model &m, Workspace &ws, double h, const Along &along, double step, std::vector<char> *on = nullptr) {
  const size_t F = ws.active.size(), nj = m.n_joints();
  ++ws.counts[2];
  double slope = (along.xd + step * along.dd) / h - along.rd;
  for (size_t k = 0; k < F; ++k) {
    const laws::EndContact end = laws::end_contact(m.contact, ws.force[k], ws.gain[k], ws.fn[k], ws.du[k] + step * ws.du_d[k]);
    slope -= end.force.dot(ws.du_d[k]);
    if (on) (*on)[k] = piece_of(end);
  }
  for (size_t j = 0; j < nj; ++j) {
    const laws::EndTorque end = laws::end_torque(ws.tau[j], ws.servo_gain[j], m.effort[j], ws.dqd[j] + step * ws.dqd_d[j]);
    slope -= end.torque * ws.dqd_d[j];
    if (on) (*on)[F + j] = end.piece;
  }
  return slope;
}

// The step along d (as torch_backend._line_search): 1 where phi's slope s1 there is <= 0 (to
// rounding); else the root of the (monotone) slope in (0, 1) by false position with the Illinois
// rule, to a rounding of the slope's rise; 0 where d does not descend (s0, phi's own slope at 0,
// not negative). slope(t): phi's slope at step t.
template <class Slope>
double line_search(const SolverParams &p, double s0, double s1, Slope &&slope) {
  const double close = p.secant_slack * std::abs(s1 - s0);
  double alpha = s1 <= close ? 1.0 : 0.0;
  if (s1 > close && s0 < 0.0) {
    double lo = 0.0, s_lo = s0, hi = 1.0, s_hi = s1;
    int side = 0;
    alpha = -1.0;
    for (int k = 0; k < p.line_search && alpha < 0.0; ++k) {
      const double t = lo + (hi - lo) * (-s_lo) / (s_hi - s_lo);
      const double st = slope(t);
      if (std::abs(st) <= close) alpha = t;
      else if (st < 0.0) lo = t, s_lo = st, s_hi *= side < 0 ? 0.5 : 1.0, side = -1;
      else hi = t, s_hi = st, s_lo *= side > 0 ? 0.5 : 1.0, side = 1;
    }
    if (alpha < 0.0) alpha = lo;
  }
  return alpha;
}

// The end-of-substep forces and torques are minus the gradients of convex potentials, so the
// velocity change x = v_next - v minimises phi(x) = x' lhs0 x / 2h - rhs0' x + the potentials
// (contact.py): Newton's method from ws.x over the points in the solve, each step to the minimum
// of phi along it (as torch_backend's newton), ending once a step is below the tolerance or
// solves phi exactly. first: the substep's first round,
// whose first step continues each servo torque from its piece at the last substep's end; a later
// round (points entered) goes on from its x.
void newton(const Model &m, Workspace &ws, double h, bool first) {
  pin::Data &data = ws.data;
  const size_t F = ws.active.size(), nj = m.n_joints();
  Vec &d = ws.d;
  ws.pieces.resize(F + nj), ws.landed.resize(F + nj);
  for (int it = 0; it < m.solver.iterations; ++it) {
    const Assembly sys = assemble(m, ws, h, first && it == 0);
    pin::cholesky::decompose(m.pin, data);
    ws.a = ws.rhs;
    pin::cholesky::solve(m.pin, data, ws.a);
    ++ws.counts[1];
    d = -h * ws.a;
    if (!sys.guessed && d.cwiseAbs().maxCoeff() < m.solver.tolerance) break;  // converged: the torch twin's further steps are as small
    for (size_t k = 0; k < F; ++k) ws.du_d[k] = point_velocity(m, ws, ws.active[k], d);
    for (size_t j = 0; j < nj; ++j) ws.dqd_d[j] = d[m.v_index[j]];
    ws.a.noalias() = ws.lhs0 * d;
    const Along along{ws.lx.dot(d), ws.a.dot(d), ws.rhs0.dot(d)};
    // s0 is phi's own slope at 0 (the first step's model may continue a torque from another
    // piece); the full step's pass also notes the pieces it lands on, for the exit test below
    const double s0 = ws.rhs.dot(d) + (sys.guessed ? ws.guess_error.dot(ws.dqd_d) : 0.0),
                 s1 = slope_at(m, ws, h, along, 1.0, &ws.landed);
    const double alpha = line_search(m.solver, s0, s1, [&](double t) { return slope_at(m, ws, h, along, t); });
    ws.x += alpha * d;
    for (size_t k = 0; k < F; ++k) ws.du[k] += alpha * ws.du_d[k];
    for (size_t j = 0; j < nj; ++j) ws.dqd[j] += alpha * ws.dqd_d[j];
    if (alpha == 1.0 && !sys.curved && ws.landed == ws.pieces) break;
  }
}

// A sphere left out that the solved velocity carries below the ground (a foot the servos turn
// down within the substep) would have a force there: it enters, and the solve goes on from its
// answer, until none is left out that would push. The answer is then the minimum over every
// sphere, as the torch twin's gathered solve gives it. Leaves ws.v_next = v + x.
void admit(const Model &m, Workspace &ws, RobotState &s, double h, const VecMap &v) {
  pin::Data &data = ws.data;
  Eigen::Map<const Vec> vc(s.v, m.pin.nv);
  for (;;) {
    ws.v_next = vc + ws.x;
    joint_velocities(m, data, ws.v_next);  // data.v at v_next
    const size_t before = ws.active.size();
    for (size_t i = 0; i < m.n_points(); ++i)
      if (!ws.inside[i] && m.radius[i] - ws.pos[i].z() - h * point_vz(m, data, i) > 0.0) {
        ws.active.push_back(i), ws.inside[i] = 1;
        enter(m, ws, s, h, v, i, ws.x);
      }
    if (ws.active.size() == before) break;
    ws.counts[3] += static_cast<long long>(ws.active.size() - before);
    newton(m, ws, h, false);
  }
}

// contact.end_contact at the solution: the forces (none on a sphere left out, which is not
// touching), the slipping points' anchors dragged; each torque's piece for the next substep;
// min_normal: the smallest of the feet's normal forces so far (a foot left out has none).
void finish(const Model &m, Workspace &ws, RobotState &s, double &min_normal) {
  const ContactParams &c = m.contact;
  const size_t F = ws.active.size();
  for (size_t i = 0; i < m.n_points(); ++i)
    if (!ws.inside[i]) {
      s.touching[i] = false;
      Eigen::Map<Vec3>(s.last_force + 3 * i).setZero();
    }
  for (size_t j = 0; j < m.n_joints(); ++j)
    ws.torque_pieces[j] = laws::end_torque(ws.tau[j], ws.servo_gain[j], m.effort[j], ws.dqd[j]).piece;
  if (std::any_of(ws.inside.begin(), ws.inside.begin() + m.n_feet, [](char in) { return !in; }))
    min_normal = std::min(min_normal, 0.0);
  for (size_t k = 0; k < F; ++k) {
    const size_t i = ws.active[k];
    const laws::EndContact end = laws::end_contact(c, ws.force[k], ws.gain[k], ws.fn[k], ws.du[k]);
    Eigen::Map<Vec3>(s.last_force + 3 * i) = end.force;
    if (static_cast<int>(i) < m.n_feet) min_normal = std::min(min_normal, end.force.z());
    if (end.slipping) {
      s.anchor[2 * i] = ws.pos[i].x() + end.force.x() / c.tangential_stiffness;
      s.anchor[2 * i + 1] = ws.pos[i].y() + end.force.y() / c.tangential_stiffness;
    }
  }
}

// Semi-implicit Euler with the base's linear velocity carried in world axes (as
// torch_rigid_body.advance, which says why): the base turns by exp3(h w_next) and the joints
// move (pinocchio::integrate of a step without translation), the base origin moves by h times
// its world velocity, which is then expressed in the new base frame. q, v: the state, stepped in
// place from v to ws.v_next (data.oMi: the base's placement at q).
void advance(const Model &m, Workspace &ws, double h, VecMap &q, VecMap &v) {
  const pin::Data &data = ws.data;
  Eigen::Map<const Vec> vc(v.data(), m.pin.nv);
  const Vec3 world = data.oMi[1].rotation() * (ws.v_next.head<3>() + h * vc.segment<3>(3).cross(vc.head<3>()));
  Vec step = h * ws.v_next;
  step.head<3>().setZero();
  pin::integrate(m.pin, Vec(q), step, q);
  q.head<3>() += h * world;
  const Eigen::Quaterniond turned(q[6], q[3], q[4], q[5]);
  v = ws.v_next;
  v.head<3>() = turned.toRotationMatrix().transpose() * world;
}

// The stages up to the solve's answer (ws.x, ws.du, ws.dqd over ws.active), for s's state.
void solve(const Model &m, Workspace &ws, RobotState &s, double h, double &deepest) {
  const Index nq = m.pin.nq, nv = m.pin.nv;
  VecMap q(s.q, nq), v(s.v, nv);
  kinematics(m, ws, q, v);
  broadphase(m, ws, h, deepest);
  begin_points(ws);
  ws.x.setZero(nv);
  for (size_t i : ws.active) enter(m, ws, s, h, v, i, ws.x);
  joint_terms(m, ws, s, h, q, v);
  const size_t nj = m.n_joints();
  ws.dqd.setZero(nj), ws.dqd_d.resize(nj), ws.guess_error.resize(nj);
  newton(m, ws, h, true);
  admit(m, ws, s, h, v);
}

// One substep of s's robot, in place.
void substep(const Model &m, Workspace &ws, RobotState &s, double h, double &min_normal, double &deepest) {
  solve(m, ws, s, h, deepest);
  finish(m, ws, s, min_normal);
  VecMap q(s.q, m.pin.nq), v(s.v, m.pin.nv);
  advance(m, ws, h, q, v);
}

// The frame's end, by one forward kinematics: how deep the deepest contact sphere reaches into
// the ground in state s (m; < 0: none touches), and the feet's centres, written to feet
// (n_feet x 3; the same arithmetic as point_positions, so the trial loop reads them from here).
double end_points(const Model &m, Workspace &ws, const RobotState &s, double *feet) {
  pin::forwardKinematics(m.pin, ws.data, Eigen::Map<const Vec>(s.q, m.pin.nq));
  double deepest = -std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < m.n_points(); ++i) {
    const bool foot = static_cast<int>(i) < m.n_feet;
    const Vec3 p = foot ? pin::updateFramePlacement(m.pin, ws.data, m.feet[i]).translation()
                        : ws.data.oMi[m.joint[i]].act(m.offset[i]);
    if (foot) Eigen::Map<Vec3>(feet + 3 * i) = p;
    deepest = std::max(deepest, m.radius[i] - p.z());
  }
  return deepest;
}

inline bool sane(const Model &m, const RobotState &s) {
  for (Index i = 0; i < m.pin.nq; ++i)
    if (!std::isfinite(s.q[i])) return false;
  for (Index i = 0; i < m.pin.nv; ++i)
    if (!(std::abs(s.v[i]) < m.guard.suspect_speed)) return false;
  return true;
}

// A frame; a robot whose state runs away within it (faster than suspect_speed) or whose
// contact sphere ends a substep deeper than suspect_depth in the ground (a fast foot that
// the start-of-substep contact test saw above it) redoes it from its start with substeps
// refine times finer. A state that still runs away is left
// as it is for the Python side to raise.
void frame(const Model &m, Workspace &ws, RobotState &s, int substeps, double h, double &min_normal, bool &refined,
           double *feet) {
  const size_t F = m.n_points();
  std::vector<double> start(s.q, s.q + m.pin.nq), start_v(s.v, s.v + m.pin.nv),
      start_anchor(s.anchor, s.anchor + 2 * F);
  std::vector<char> start_touching(s.touching, s.touching + F);
  min_normal = std::numeric_limits<double>::infinity();
  ws.torque_pieces.assign(m.n_joints(), 0);
  double deepest = 0.0, start_depth = 0.0;  // the frame's start was the last frame's end, checked then
  for (int k = 0; k < substeps; ++k) substep(m, ws, s, h, min_normal, k == 0 ? start_depth : deepest);
  refined = false;
  if (sane(m, s) && !(std::max(deepest, end_points(m, ws, s, feet)) > m.guard.suspect_depth)) return;
  std::copy(start.begin(), start.end(), s.q);
  std::copy(start_v.begin(), start_v.end(), s.v);
  std::copy(start_anchor.begin(), start_anchor.end(), s.anchor);
  for (size_t i = 0; i < F; ++i) s.touching[i] = start_touching[i];
  refined = true;
  min_normal = std::numeric_limits<double>::infinity();
  ws.torque_pieces.assign(m.n_joints(), 0);
  const int refine = m.guard.refine;
  for (int k = 0; k < substeps * refine; ++k) substep(m, ws, s, h / refine, min_normal, start_depth);
  if (std::all_of(s.q, s.q + m.pin.nq, [](double x) { return std::isfinite(x); })) end_points(m, ws, s, feet);
  else std::fill(feet, feet + 3 * m.n_feet, std::numeric_limits<double>::quiet_NaN());
}

}  // namespace stage
class NativeModel {
 public:
  NativeModel(const std::string &serialized, PointSpec points, JointSpec joints, const ContactParams &contact,
              const ServoParams &servo, const SolverParams &solver, const GuardParams &guard)
      : m_(make_model(serialized, std::move(points), std::move(joints), contact, servo, solver, guard)) {}

  int nq() const { return m_.pin.nq; }
  int nv() const { return m_.pin.nv; }
  int n_feet() const { return m_.n_feet; }
  int n_points() const { return static_cast<int>(m_.n_points()); }
  int n_joints() const { return static_cast<int>(m_.n_joints()); }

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
    const size_t B = q.shape(0), F = m_.n_points(), nj = m_.n_joints();
    check_state(q, v, anchor, touching, base_force, targets);
    check(last_force, {B, F, 3}, "last_force");
    check(min_normal, {B}, "min_normal");
    check(refined, {B}, "refined");
    check(feet, {B, size_t(m_.n_feet), 3}, "feet");
    if (substeps < 1 || !(h > 0) || !std::isfinite(h)) throw std::invalid_argument("substeps >= 1 and h > 0 needed");
    for (size_t i = 0; i < B * nj; ++i)
      if (!std::isfinite(targets.data()[i])) throw std::invalid_argument("targets contain NaN or infinite values");
    const int T = std::max(1, std::min<int>(threads, static_cast<int>(B)));
    auto run = [&](size_t begin, size_t end) {
      auto ws = acquire();
      for (size_t b = begin; b < end; ++b) {
        RobotState s = robot(b, q, v, anchor, touching, base_force, last_force, targets);
        stage::frame(m_, *ws, s, substeps, h, min_normal.data()[b], refined.data()[b], feet.data() + b * m_.n_feet * 3);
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
    check(q, {B, size_t(m_.pin.nq)}, "q");
    check(out, {B, F, 3}, "out");
    if (F > m_.n_points()) throw std::invalid_argument("out has more points than the model");
    auto ws = acquire();
    for (size_t b = 0; b < B; ++b) {
      pin::framesForwardKinematics(m_.pin, ws->data, Eigen::Map<const Vec>(q.data() + b * m_.pin.nq, m_.pin.nq));
      for (size_t i = 0; i < F; ++i)
        Eigen::Map<Vec3>(out.data() + (b * F + i) * 3) = static_cast<int>(i) < m_.n_feet
            ? ws->data.oMf[m_.feet[i]].translation() : ws->data.oMi[m_.joint[i]].act(m_.offset[i]);
    }
    release(std::move(ws));
  }

  // Free dynamics by Pinocchio's ABA, tau over all dofs: out (B, nv).
  void accelerations(Array<double> q, Array<double> v, Array<double> tau, Array<double> out) {
    const size_t B = q.shape(0), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(tau, {B, nv}, "tau");
    check(out, {B, nv}, "out");
    auto ws = acquire();
    for (size_t b = 0; b < B; ++b)
      Eigen::Map<Vec>(out.data() + b * nv, nv) =
          pin::aba(m_.pin, ws->data, Eigen::Map<const Vec>(q.data() + b * nq, nq),
                   Eigen::Map<const Vec>(v.data() + b * nv, nv), Eigen::Map<const Vec>(tau.data() + b * nv, nv));
    release(std::move(ws));
  }

  // --- the stages one by one, for B robots (the parity tests' entry points) --------------------
  // stage::kinematics: M (B, nv, nv) and nle (B, nv).
  void kinematics(Array<double> q, Array<double> v, Array<double> M, Array<double> nle) {
    const size_t B = q.shape(0), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(M, {B, nv, nv}, "M");
    check(nle, {B, nv}, "nle");
    each(B, [&](Workspace &ws, size_t b) {
      VecMap qb(q.data() + b * nq, nq), vb(v.data() + b * nv, nv);
      stage::kinematics(m_, ws, qb, vb);
      Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(M.data() + b * nv * nv, nv, nv) = ws.data.M;
      Eigen::Map<Vec>(nle.data() + b * nv, nv) = ws.data.nle;
    });
  }

  // stage::broadphase: every sphere's centre pos (B, P, 3) and whether it is in the solve from
  // the start, inside (B, P).
  void broadphase(Array<double> q, Array<double> v, double h, Array<double> pos, Array<bool> inside) {
    const size_t B = q.shape(0), P = m_.n_points(), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(pos, {B, P, 3}, "pos");
    check(inside, {B, P}, "inside");
    each(B, [&](Workspace &ws, size_t b) {
      VecMap qb(q.data() + b * nq, nq), vb(v.data() + b * nv, nv);
      double deepest = 0.0;
      stage::kinematics(m_, ws, qb, vb);
      stage::broadphase(m_, ws, h, deepest);
      for (size_t i = 0; i < P; ++i) {
        Eigen::Map<Vec3>(pos.data() + (b * P + i) * 3) = ws.pos[i];
        inside.data()[b * P + i] = ws.inside[i];
      }
    });
  }

  // stage::enter for every sphere (in the solve or not): its linear Jacobian jac (B, P, 3, nv),
  // velocity vel (B, P, 3), start-of-substep law force, gain (B, P, 3) and fn (B, P); anchor and
  // touching updated in place.
  void contact_terms(Array<double> q, Array<double> v, double h, Array<double> anchor, Array<bool> touching,
                     Array<double> jac, Array<double> vel, Array<double> force, Array<double> gain, Array<double> fn) {
    const size_t B = q.shape(0), P = m_.n_points(), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(anchor, {B, P, 2}, "anchor");
    check(touching, {B, P}, "touching");
    check(jac, {B, P, 3, nv}, "jac");
    for (auto [a, name] : {std::pair{&vel, "vel"}, {&force, "force"}, {&gain, "gain"}}) check(*a, {B, P, 3}, name);
    check(fn, {B, P}, "fn");
    each(B, [&](Workspace &ws, size_t b) {
      RobotState s{q.data() + b * nq, v.data() + b * nv, anchor.data() + b * P * 2, nullptr, nullptr,
                   touching.data() + b * P, nullptr};
      VecMap qb(s.q, nq), vb(s.v, nv);
      double deepest = 0.0;
      stage::kinematics(m_, ws, qb, vb);
      stage::broadphase(m_, ws, h, deepest);
      stage::begin_points(ws);
      const Vec x = Vec::Zero(nv);
      for (size_t i = 0; i < P; ++i) {
        stage::enter(m_, ws, s, h, vb, i, x);
        double *J = jac.data() + (b * P + i) * 3 * nv;
        std::fill(J, J + 3 * nv, 0.0);
        for (size_t a = 0; a < m_.cols[i].size(); ++a)
          for (Index r = 0; r < 3; ++r) J[r * nv + m_.cols[i][a]] = ws.point_jac[i](r, a);
        Eigen::Map<Vec3>(vel.data() + (b * P + i) * 3) = ws.vel[i];
        Eigen::Map<Vec3>(force.data() + (b * P + i) * 3) = ws.force[i];
        Eigen::Map<Vec3>(gain.data() + (b * P + i) * 3) = ws.gain[i];
        fn.data()[b * P + i] = ws.fn[i];
      }
    });
  }

  // stage::joint_terms: phi's constant terms rhs0 (B, nv) and lhs0 (B, nv, nv), the servos'
  // torques tau and implicit gains (B, n_joints).
  void joint_terms(Array<double> q, Array<double> v, Array<double> targets, Array<double> base_force, double h,
                   Array<double> rhs0, Array<double> lhs0, Array<double> tau, Array<double> gain) {
    const size_t B = q.shape(0), nj = m_.n_joints(), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(targets, {B, nj}, "targets");
    check(base_force, {B, 3}, "base_force");
    check(rhs0, {B, nv}, "rhs0");
    check(lhs0, {B, nv, nv}, "lhs0");
    check(tau, {B, nj}, "tau");
    check(gain, {B, nj}, "gain");
    each(B, [&](Workspace &ws, size_t b) {
      RobotState s{q.data() + b * nq, v.data() + b * nv, nullptr, base_force.data() + b * 3, nullptr, nullptr,
                   targets.data() + b * nj};
      VecMap qb(s.q, nq), vb(s.v, nv);
      stage::kinematics(m_, ws, qb, vb);
      stage::joint_terms(m_, ws, s, h, qb, vb);
      Eigen::Map<Vec>(rhs0.data() + b * nv, nv) = ws.rhs0;
      Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(lhs0.data() + b * nv * nv, nv, nv) = ws.lhs0;
      Eigen::Map<Vec>(tau.data() + b * nj, nj) = ws.tau;
      Eigen::Map<Vec>(gain.data() + b * nj, nj) = ws.servo_gain;
    });
  }

  // stage::solve then stage::finish: the velocity change x (B, nv) that the substep's solve
  // finds, each sphere's end force last_force (B, P, 3), anchor and touching (in place), whether
  // it ended in the solve inside (B, P), and each torque's piece at the end, torque_pieces
  // (B, n_joints; in: the pieces the first step continues, 0 at a frame's start).
  void solve(Array<double> q, Array<double> v, Array<double> anchor, Array<bool> touching, Array<double> base_force,
             Array<double> targets, double h, Array<int8_t> torque_pieces, Array<double> x, Array<double> last_force,
             Array<bool> inside) {
    const size_t B = q.shape(0), P = m_.n_points(), nj = m_.n_joints(), nq = m_.pin.nq, nv = m_.pin.nv;
    check_state(q, v, anchor, touching, base_force, targets);
    check(torque_pieces, {B, nj}, "torque_pieces");
    check(x, {B, nv}, "x");
    check(last_force, {B, P, 3}, "last_force");
    check(inside, {B, P}, "inside");
    each(B, [&](Workspace &ws, size_t b) {
      RobotState s = robot(b, q, v, anchor, touching, base_force, last_force, targets);
      ws.torque_pieces.assign(torque_pieces.data() + b * nj, torque_pieces.data() + (b + 1) * nj);
      double deepest = 0.0, min_normal = 0.0;
      stage::solve(m_, ws, s, h, deepest);
      stage::finish(m_, ws, s, min_normal);
      Eigen::Map<Vec>(x.data() + b * nv, nv) = ws.x;
      for (size_t i = 0; i < P; ++i) inside.data()[b * P + i] = ws.inside[i];
      std::copy(ws.torque_pieces.begin(), ws.torque_pieces.end(), torque_pieces.data() + b * nj);
    });
  }

  // stage::advance: q, v stepped in place by semi-implicit Euler to the velocity v_next (B, nv).
  void advance(Array<double> q, Array<double> v, Array<double> v_next, double h) {
    const size_t B = q.shape(0), nq = m_.pin.nq, nv = m_.pin.nv;
    check(q, {B, nq}, "q");
    check(v, {B, nv}, "v");
    check(v_next, {B, nv}, "v_next");
    each(B, [&](Workspace &ws, size_t b) {
      VecMap qb(q.data() + b * nq, nq), vb(v.data() + b * nv, nv);
      stage::kinematics(m_, ws, qb, vb);  // the base's placement data.oMi[1], as a substep has it
      ws.v_next = Eigen::Map<const Vec>(v_next.data() + b * nv, nv);
      stage::advance(m_, ws, h, qb, vb);
    });
  }

 private:
  void check_state(const Array<double> &q, const Array<double> &v, const Array<double> &anchor,
                   const Array<bool> &touching, const Array<double> &base_force, const Array<double> &targets) const {
    const size_t B = q.shape(0), F = m_.n_points();
    check(q, {B, size_t(m_.pin.nq)}, "q");
    check(v, {B, size_t(m_.pin.nv)}, "v");
    check(anchor, {B, F, 2}, "anchor");
    check(touching, {B, F}, "touching");
    check(base_force, {B, 3}, "base_force");
    check(targets, {B, m_.n_joints()}, "targets");
  }
  RobotState robot(size_t b, Array<double> &q, Array<double> &v, Array<double> &anchor, Array<bool> &touching,
                   Array<double> &base_force, Array<double> &last_force, Array<double> &targets) const {
    const size_t F = m_.n_points(), nj = m_.n_joints();
    return {q.data() + b * m_.pin.nq, v.data() + b * m_.pin.nv, anchor.data() + b * F * 2, base_force.data() + b * 3,
            last_force.data() + b * F * 3, touching.data() + b * F, targets.data() + b * nj};
  }
  template <class Each> void each(size_t B, Each &&f) {
    auto ws = acquire();
    for (size_t b = 0; b < B; ++b) f(*ws, b);
    release(std::move(ws));
  }
  std::unique_ptr<Workspace> acquire() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (!spare_.empty()) {
        auto ws = std::move(spare_.back());
        spare_.pop_back();
        return ws;
      }
    }
    return std::make_unique<Workspace>(m_);
  }
  void release(std::unique_ptr<Workspace> ws) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (size_t i = 0; i < counts_.size(); ++i) counts_[i] += ws->counts[i];
    ws->counts.fill(0);
    spare_.push_back(std::move(ws));
  }

  const Model m_;
  mutable std::mutex mutex_;
  std::vector<std::unique_ptr<Workspace>> spare_;
  std::array<long long, 4> counts_{};
};

// The laws batched over rows (points or joints), for the parity tests: outputs are written in
// place, as by NativeModel::step.
static Vec3 row3(const Array<double> &a, size_t i) { return Eigen::Map<const Vec3>(a.data() + 3 * i); }

// As in a substep, for spheres in the solve: one in the ground is touching, and anchors where it
// first touched; one above it is not (its normal law speculative).
void contact_law(const ContactParams &c, double h, Array<double> pos, Array<double> vel, Array<double> radius,
                 Array<double> anchor, Array<bool> touching, Array<double> force, Array<double> gain,
                 Array<double> fn) {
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

void servo_law(const ServoParams &p, double h, Array<double> target, Array<double> q, Array<double> qd,
               Array<double> tau, Array<double> gain) {
  const size_t N = q.shape(0);
  for (auto [a, name] : {std::pair{&target, "target"}, {&qd, "qd"}, {&tau, "tau"}, {&gain, "gain"}}) check(*a, {N}, name);
  for (size_t j = 0; j < N; ++j) laws::servo(p, h, target.data()[j], q.data()[j], qd.data()[j], tau.data()[j], gain.data()[j]);
}

void stop_law(const ServoParams &p, double h, Array<double> q, Array<double> qd, Array<double> lower,
              Array<double> upper, Array<double> tau, Array<double> gain) {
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

void end_contact_law(const ContactParams &c, Array<double> force, Array<double> gain, Array<double> fn,
                     Array<double> du, Array<double> out, Array<double> stiffness, Array<bool> slipping) {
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

// stage::line_search on a slope given as a function (phi's slope along a step, monotone).
double line_search(const SolverParams &p, double s0, double s1, const std::function<double(double)> &slope) {
  return stage::line_search(p, s0, s1, slope);
}

NB_MODULE(_native, m) {
  m.doc() = "Whole control frames of B legged robots on Pinocchio's C++ API (dynamics.native_backend).";
  m.attr("pinocchio_version") = PINOCCHIO_VERSION;
  nb::class_<ContactParams>(m, "ContactParams")
      .def(nb::init<double, double, double, double, double>(), nb::arg("stiffness"), nb::arg("damping"),
           nb::arg("tangential_stiffness"), nb::arg("tangential_damping"), nb::arg("friction"))
      .def_ro("stiffness", &ContactParams::stiffness)
      .def_ro("damping", &ContactParams::damping)
      .def_ro("tangential_stiffness", &ContactParams::tangential_stiffness)
      .def_ro("tangential_damping", &ContactParams::tangential_damping)
      .def_ro("friction", &ContactParams::friction);
  nb::class_<ServoParams>(m, "ServoParams")
      .def(nb::init<double, double, double, double, double>(), nb::arg("position_gain"), nb::arg("velocity_gain"),
           nb::arg("max_velocity"), nb::arg("stop_stiffness"), nb::arg("stop_damping"))
      .def_ro("position_gain", &ServoParams::position_gain)
      .def_ro("velocity_gain", &ServoParams::velocity_gain)
      .def_ro("max_velocity", &ServoParams::max_velocity)
      .def_ro("stop_stiffness", &ServoParams::stop_stiffness)
      .def_ro("stop_damping", &ServoParams::stop_damping);
  nb::class_<SolverParams>(m, "SolverParams")
      .def(nb::init<int, int, double, double>(), nb::arg("iterations"), nb::arg("line_search"), nb::arg("tolerance"),
           nb::arg("secant_slack"))
      .def_ro("iterations", &SolverParams::iterations)
      .def_ro("line_search", &SolverParams::line_search)
      .def_ro("tolerance", &SolverParams::tolerance)
      .def_ro("secant_slack", &SolverParams::secant_slack);
  nb::class_<GuardParams>(m, "GuardParams")
      .def(nb::init<int, double, double>(), nb::arg("refine"), nb::arg("suspect_speed"), nb::arg("suspect_depth"))
      .def_ro("refine", &GuardParams::refine)
      .def_ro("suspect_speed", &GuardParams::suspect_speed)
      .def_ro("suspect_depth", &GuardParams::suspect_depth);
  nb::class_<PointSpec>(m, "PointSpec")
      .def(nb::init<std::vector<Index>, std::vector<double>, std::vector<double>, std::vector<Index>>(),
           nb::arg("joint"), nb::arg("offset"), nb::arg("radius"), nb::arg("foot_frames"));
  nb::class_<JointSpec>(m, "JointSpec")
      .def(nb::init<std::vector<Index>, std::vector<Index>, std::vector<double>, std::vector<double>,
                    std::vector<double>>(),
           nb::arg("q_index"), nb::arg("v_index"), nb::arg("lower"), nb::arg("upper"), nb::arg("effort"));
  nb::class_<NativeModel>(m, "NativeModel")
      .def(nb::init<const std::string &, PointSpec, JointSpec, const ContactParams &, const ServoParams &,
                    const SolverParams &, const GuardParams &>(),
           nb::arg("serialized"), nb::arg("points"), nb::arg("joints"), nb::arg("contact"), nb::arg("servo"),
           nb::arg("solver"), nb::arg("guard"))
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
           nb::arg("out"))
      .def("kinematics", &NativeModel::kinematics, nb::arg("q"), nb::arg("v"), nb::arg("M"), nb::arg("nle"))
      .def("broadphase", &NativeModel::broadphase, nb::arg("q"), nb::arg("v"), nb::arg("h"), nb::arg("pos"),
           nb::arg("inside"))
      .def("contact_terms", &NativeModel::contact_terms, nb::arg("q"), nb::arg("v"), nb::arg("h"), nb::arg("anchor"),
           nb::arg("touching"), nb::arg("jac"), nb::arg("vel"), nb::arg("force"), nb::arg("gain"), nb::arg("fn"))
      .def("joint_terms", &NativeModel::joint_terms, nb::arg("q"), nb::arg("v"), nb::arg("targets"),
           nb::arg("base_force"), nb::arg("h"), nb::arg("rhs0"), nb::arg("lhs0"), nb::arg("tau"), nb::arg("gain"))
      .def("solve", &NativeModel::solve, nb::arg("q"), nb::arg("v"), nb::arg("anchor"), nb::arg("touching"),
           nb::arg("base_force"), nb::arg("targets"), nb::arg("h"), nb::arg("torque_pieces"), nb::arg("x"),
           nb::arg("last_force"), nb::arg("inside"))
      .def("advance", &NativeModel::advance, nb::arg("q"), nb::arg("v"), nb::arg("v_next"), nb::arg("h"));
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
  m.def("line_search", &line_search, nb::arg("solver"), nb::arg("s0"), nb::arg("s1"), nb::arg("slope"));
}
