// nlinkbln's shim around Pinocchio's C++ dynamics: plain C functions the package's compiled
// kernels call through a function pointer (nlinkbln/_native/__init__.py builds and loads it).
//
// A model crosses from Python as Pinocchio's own text serialization (pin.Model.saveToString),
// so the C++ model is the Python one, joint for joint; the functions below are the ones the
// Python bindings call (aba in the LOCAL convention, rnea, computeCoriolisMatrix,
// computeGeneralizedGravity). Every function returns 0, or -1 if Pinocchio threw.
#include <chrono>
#include <string>
#include "pinocchio/multibody.hpp"
#include "pinocchio/algorithm/aba.hpp"
#include "pinocchio/algorithm/rnea.hpp"
#include "pinocchio/serialization.hpp"

namespace {
using pinocchio::Data;
using pinocchio::Model;
using Vec = Eigen::Map<const Eigen::VectorXd>;
using Out = Eigen::Map<Eigen::VectorXd>;
using OutMatrix = Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

struct Handle {
  Model model;
  Data data;
};

Handle* handle(void* p) { return static_cast<Handle*>(p); }
}  // namespace

extern "C" {

long nb_abi() { return 1; }

void* nb_model_new(const char* text, long length) {
  try {
    Handle* h = new Handle();
    h->model.loadFromString(std::string(text, static_cast<size_t>(length)));
    h->data = Data(h->model);
    return h;
  } catch (...) {
    return nullptr;
  }
}

void nb_model_free(void* p) { delete handle(p); }

long nb_model_sizes(void* p, long* nq, long* nv) {
  *nq = handle(p)->model.nq;
  *nv = handle(p)->model.nv;
  return 0;
}

long nb_aba(void* p, const double* q, const double* v, const double* tau, double* out) {
  try {
    Handle* h = handle(p);
    const Model& m = h->model;
    Out(out, m.nv) = pinocchio::aba(m, h->data, Vec(q, m.nq), Vec(v, m.nv), Vec(tau, m.nv),
                                    pinocchio::Convention::LOCAL);
    return 0;
  } catch (...) {
    return -1;
  }
}

long nb_rnea(void* p, const double* q, const double* v, const double* a, double* out) {
  try {
    Handle* h = handle(p);
    const Model& m = h->model;
    Out(out, m.nv) = pinocchio::rnea(m, h->data, Vec(q, m.nq), Vec(v, m.nv), Vec(a, m.nv));
    return 0;
  } catch (...) {
    return -1;
  }
}

long nb_coriolis(void* p, const double* q, const double* v, double* out) {
  try {
    Handle* h = handle(p);
    const Model& m = h->model;
    OutMatrix(out, m.nv, m.nv) = pinocchio::computeCoriolisMatrix(m, h->data, Vec(q, m.nq), Vec(v, m.nv));
    return 0;
  } catch (...) {
    return -1;
  }
}

long nb_gravity(void* p, const double* q, double* out) {
  try {
    Handle* h = handle(p);
    const Model& m = h->model;
    Out(out, m.nv) = pinocchio::computeGeneralizedGravity(m, h->data, Vec(q, m.nq));
    return 0;
  } catch (...) {
    return -1;
  }
}

// Seconds per ABA call over `repeats` calls at (q, v, tau), timed in C++ (the bench's unit).
double nb_aba_seconds(void* p, const double* q, const double* v, const double* tau, double* out, long repeats) {
  const auto start = std::chrono::steady_clock::now();
  for (long k = 0; k < repeats; ++k) nb_aba(p, q, v, tau, out);
  const std::chrono::duration<double> took = std::chrono::steady_clock::now() - start;
  return took.count() / static_cast<double>(repeats > 0 ? repeats : 1);
}

}  // extern "C"
