/* mre_control.native._fastpath: the control path's messages moved in C on rcl, under
 * Python nodes.
 *
 * A node built with rclpy keeps its parameters, services, diagnostics and side topics
 * in rclpy; its control-path subscriptions are created here, on the same rcl node
 * (rclpy's ``node.handle.pointer``), outside rclpy's executor, and are waited on here
 * with the GIL released. Messages are taken into preallocated C messages and handed to
 * Python as tuples of floats; publishing fills a preallocated C message and calls
 * rcl_publish on an rclpy publisher (``publisher.handle.pointer``). What this saves is
 * rclpy's executor and its Python message objects (docs/benchmarks.md, "Floor").
 *
 *   Reader(owner, node_pointer, kind, topic, reliable, depth, type_support=None)
 *           kind: "joint_state", "wrench", "imu", or "serialized" (any type: type_support is
 *           the rclpy message class's _TYPE_SUPPORT capsule)
 *   reader.take() -> None | (stamp_ns, names, position, velocity, effort)   joint_state
 *                       | (stamp_ns, fx, fy, fz, tx, ty, tz)                 wrench
 *                       | (stamp_ns, ax, ay, az, (9 covariance floats))      imu
 *                       | bytes (the CDR message, as rclpy's raw=True)       serialized
 *   reader.take_timed() -> None | (bytes, source_ns, received_ns)   serialized: with the
 *           middleware's send and receive times [ns, system clock; 0: not known]
 *   Writer(owner, publisher_pointer, kind, names=(), frame_id="")
 *   writer.publish_joint_state(stamp_ns, position, velocity, effort)
 *   writer.publish_wrench(stamp_ns, fx, fy, fz, tx, ty, tz)
 *   writer.publish_imu(stamp_ns, ax, ay, az)   kind "imu" (writers only)
 *   writer.republish()                      the last message again, unchanged
 *   WaitSet(owner, context_pointer, readers, events=True)
 *   waitset.wait(timeout_ns, spin_ns=0, quiet=0) -> int   bit i set: readers[i] has
 *           data (0: timed out, or woken); the last spin_ns of the timeout are polled,
 *           not slept; readers in the bit mask quiet do not end the wait (events)
 *   waitset.wake()                    end a wait now (any thread, even while waiting)
 *   waitset.events                    True: waits on the middleware's new-message
 *           callbacks; False: on rcl_wait (asked for, or the rmw has no callbacks)
 *
 * ``owner`` is the Python object whose lifetime guards the pointer (the rclpy Node,
 * publisher or context); it is kept referenced until this object is destroyed. Stamps
 * are ROS time in integer nanoseconds (header.stamp sec * 1e9 + nanosec).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <errno.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include <geometry_msgs/msg/wrench_stamped.h>
#include <rcl/error_handling.h>
#include <rcl/rcl.h>
#include <rosidl_runtime_c/primitives_sequence_functions.h>
#include <rosidl_runtime_c/string_functions.h>
#include <sensor_msgs/msg/imu.h>
#include <sensor_msgs/msg/joint_state.h>

#include "ros_common.h"

enum Kind { KIND_JOINT_STATE = 0, KIND_WRENCH = 1, KIND_SERIALIZED = 2, KIND_IMU = 3 };

static int parse_kind(const char * kind)
{
  if (strcmp(kind, "joint_state") == 0) {
    return KIND_JOINT_STATE;
  }
  if (strcmp(kind, "wrench") == 0) {
    return KIND_WRENCH;
  }
  if (strcmp(kind, "serialized") == 0) {
    return KIND_SERIALIZED;
  }
  if (strcmp(kind, "imu") == 0) {
    return KIND_IMU;
  }
  PyErr_Format(PyExc_ValueError, "kind %s: must be joint_state, wrench, imu or serialized",
               kind);
  return -1;
}

static const rosidl_message_type_support_t * type_support(int kind)
{
  return kind == KIND_JOINT_STATE ? ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, JointState)
       : kind == KIND_IMU         ? ROSIDL_GET_MSG_TYPE_SUPPORT(sensor_msgs, msg, Imu)
                                  : ROSIDL_GET_MSG_TYPE_SUPPORT(geometry_msgs, msg, WrenchStamped);
}

/* One preallocated C message of any kind (serialized: the CDR bytes of any type). */
typedef struct
{
  sensor_msgs__msg__JointState js;
  geometry_msgs__msg__WrenchStamped wrench;
  sensor_msgs__msg__Imu imu;
  rcl_serialized_message_t ser;
} Message;

/* The typed message of ``kind`` (not serialized), and its header. */
static void * message_ptr(Message * m, int kind)
{
  return kind == KIND_JOINT_STATE ? (void *)&m->js
       : kind == KIND_IMU         ? (void *)&m->imu
                                  : (void *)&m->wrench;
}

static std_msgs__msg__Header * message_header(Message * m, int kind)
{
  return kind == KIND_JOINT_STATE ? &m->js.header
       : kind == KIND_IMU         ? &m->imu.header
                                  : &m->wrench.header;
}

static int message_init(Message * m, int kind)
{
  if (kind == KIND_JOINT_STATE) {
    return sensor_msgs__msg__JointState__init(&m->js) ? 0 : -1;
  }
  if (kind == KIND_WRENCH) {
    return geometry_msgs__msg__WrenchStamped__init(&m->wrench) ? 0 : -1;
  }
  if (kind == KIND_IMU) {
    if (!sensor_msgs__msg__Imu__init(&m->imu)) {
      return -1;
    }
    m->imu.orientation_covariance[0] = -1.0;       /* no orientation estimate */
    m->imu.angular_velocity_covariance[0] = -1.0;  /* no angular velocity */
    return 0;
  }
  m->ser = rmw_get_zero_initialized_serialized_message();
  rcutils_allocator_t alloc = rcutils_get_default_allocator();
  return rmw_serialized_message_init(&m->ser, 256, &alloc) == RMW_RET_OK ? 0 : -1;
}

static void message_fini(Message * m, int kind)
{
  if (kind == KIND_JOINT_STATE) {
    sensor_msgs__msg__JointState__fini(&m->js);
  } else if (kind == KIND_WRENCH) {
    geometry_msgs__msg__WrenchStamped__fini(&m->wrench);
  } else if (kind == KIND_IMU) {
    sensor_msgs__msg__Imu__fini(&m->imu);
  } else {
    rmw_ret_t rc = rmw_serialized_message_fini(&m->ser);
    (void)rc;
  }
}

static PyObject * rcl_error(const char * what, rcl_ret_t rc)
{
  PyErr_Format(PyExc_RuntimeError, "%s failed (%d): %s", what, (int)rc,
               rcl_get_error_string().str);
  rcl_reset_error();
  return NULL;
}

static void * pointer_of(PyObject * value)
{
  void * p = PyLong_AsVoidPtr(value);
  if (p == NULL && !PyErr_Occurred()) {
    PyErr_SetString(PyExc_ValueError, "null pointer");
  }
  return p;
}

static PyObject * double_tuple(const rosidl_runtime_c__double__Sequence * s)
{
  PyObject * t = PyTuple_New((Py_ssize_t)s->size);
  for (size_t i = 0; t != NULL && i < s->size; ++i) {
    PyTuple_SET_ITEM(t, (Py_ssize_t)i, PyFloat_FromDouble(s->data[i]));
  }
  return t;
}

/* Copy a Python sequence of floats into a C double sequence (resized when needed). */
static int fill_doubles(rosidl_runtime_c__double__Sequence * s, PyObject * seq)
{
  PyObject * fast = PySequence_Fast(seq, "position, velocity and effort must be sequences");
  if (fast == NULL) {
    return -1;
  }
  Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
  if ((size_t)n != s->size) {
    rosidl_runtime_c__double__Sequence__fini(s);
    if (!rosidl_runtime_c__double__Sequence__init(s, (size_t)n)) {
      Py_DECREF(fast);
      PyErr_NoMemory();
      return -1;
    }
  }
  PyObject ** items = PySequence_Fast_ITEMS(fast);
  for (Py_ssize_t i = 0; i < n; ++i) {
    double v = PyFloat_AsDouble(items[i]);
    if (v == -1.0 && PyErr_Occurred()) {
      Py_DECREF(fast);
      return -1;
    }
    s->data[i] = v;
  }
  Py_DECREF(fast);
  return 0;
}

/* Set a C string sequence from a Python sequence of str. */
static int fill_names(rosidl_runtime_c__String__Sequence * out, PyObject * names)
{
  PyObject * fast = PySequence_Fast(names, "names must be a sequence of str");
  if (fast == NULL) {
    return -1;
  }
  Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
  rosidl_runtime_c__String__Sequence__fini(out);
  if (!rosidl_runtime_c__String__Sequence__init(out, (size_t)n)) {
    Py_DECREF(fast);
    PyErr_NoMemory();
    return -1;
  }
  for (Py_ssize_t i = 0; i < n; ++i) {
    const char * s = PyUnicode_AsUTF8(PySequence_Fast_GET_ITEM(fast, i));
    if (s == NULL || !rosidl_runtime_c__String__assign(&out->data[i], s)) {
      Py_DECREF(fast);
      if (s != NULL) {
        PyErr_NoMemory();
      }
      return -1;
    }
  }
  Py_DECREF(fast);
  return 0;
}

/* ---- Reader ------------------------------------------------------------------------ */

typedef struct
{
  PyObject_HEAD
  PyObject * owner;
  rcl_node_t * node;
  rcl_subscription_t sub;
  int kind;
  int live;
  int busy;   /* waited on by a WaitSet with the GIL released */
  Message msg;
  atomic_size_t pending;          /* messages announced since the last take (events) */
  int announced;                  /* the rmw calls on_message for this reader */
  pthread_mutex_t cb_lock;        /* guards notifier against the rmw's thread */
  struct Notifier * notifier;     /* the events WaitSet's, while attached to one */
  unsigned long long bit;         /* ... and this reader's bit in it */
} Reader;

static void unannounce(Reader * r);

static void reader_fini(Reader * self)
{
  if (self->live) {
    unannounce(self);
    rcl_ret_t rc = rcl_subscription_fini(&self->sub, self->node);
    (void)rc;
    rcl_reset_error();
    message_fini(&self->msg, self->kind);
    self->live = 0;
  }
  Py_CLEAR(self->owner);
}

static int reader_init(Reader * self, PyObject * args, PyObject * kwds)
{
  static char * kwlist[] = {"owner", "node_pointer", "kind", "topic", "reliable", "depth",
                            "type_support", NULL};
  PyObject * owner, * ptr, * capsule = NULL;
  const char * kind_name, * topic;
  int reliable;
  Py_ssize_t depth;
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOsspn|O", kwlist, &owner, &ptr, &kind_name,
                                   &topic, &reliable, &depth, &capsule)) {
    return -1;
  }
  if (self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Reader already initialized");
    return -1;
  }
  int kind = parse_kind(kind_name);
  if (kind < 0) {
    return -1;
  }
  if (depth < 1) {
    PyErr_SetString(PyExc_ValueError, "depth must be >= 1");
    return -1;
  }
  const rosidl_message_type_support_t * ts = NULL;
  if (kind == KIND_SERIALIZED) {
    if (capsule == NULL || !PyCapsule_CheckExact(capsule)) {
      PyErr_SetString(PyExc_TypeError, "kind serialized needs type_support: the message "
                                       "class's _TYPE_SUPPORT capsule");
      return -1;
    }
    ts = PyCapsule_GetPointer(capsule, PyCapsule_GetName(capsule));
    if (ts == NULL) {
      return -1;
    }
  } else {
    ts = type_support(kind);
  }
  rcl_node_t * node = pointer_of(ptr);
  if (node == NULL) {
    return -1;
  }
  rcl_subscription_options_t opts = rcl_subscription_get_default_options();
  opts.qos = suite_qos(reliable, (size_t)depth);
  self->sub = rcl_get_zero_initialized_subscription();
  if (message_init(&self->msg, kind) != 0) {
    PyErr_NoMemory();
    return -1;
  }
  rcl_ret_t rc = rcl_subscription_init(&self->sub, node, ts, topic, &opts);
  if (rc != RCL_RET_OK) {
    message_fini(&self->msg, kind);
    rcl_error("rcl_subscription_init", rc);
    return -1;
  }
  pthread_mutex_init(&self->cb_lock, NULL);
  self->notifier = NULL;
  self->announced = 0;
  atomic_init(&self->pending, 0);
  self->node = node;
  self->kind = kind;
  self->live = 1;
  Py_INCREF(owner);
  self->owner = owner;
  return 0;
}

static void reader_dealloc(Reader * self)
{
  reader_fini(self);
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject * joint_state_tuple(const sensor_msgs__msg__JointState * m)
{
  PyObject * names = PyTuple_New((Py_ssize_t)m->name.size);
  for (size_t i = 0; names != NULL && i < m->name.size; ++i) {
    PyObject * s = PyUnicode_DecodeUTF8(m->name.data[i].data, (Py_ssize_t)m->name.data[i].size,
                                        "replace");
    if (s == NULL) {
      Py_CLEAR(names);
      break;
    }
    PyTuple_SET_ITEM(names, (Py_ssize_t)i, s);
  }
  PyObject * p = double_tuple(&m->position), * v = double_tuple(&m->velocity),
           * e = double_tuple(&m->effort);
  PyObject * out = NULL;
  if (names && p && v && e) {
    out = Py_BuildValue("(LOOOO)", (long long)stamp_ns(&m->header.stamp), names, p, v, e);
  }
  Py_XDECREF(names);
  Py_XDECREF(p);
  Py_XDECREF(v);
  Py_XDECREF(e);
  return out;
}

/* (stamp_ns, ax, ay, az, linear_acceleration_covariance as 9 floats): what the
 * estimator reads of an accelerometer's Imu; orientation and angular velocity are not
 * taken. */
static PyObject * imu_tuple(const sensor_msgs__msg__Imu * m)
{
  const double * c = m->linear_acceleration_covariance;
  PyObject * cov = Py_BuildValue("(ddddddddd)", c[0], c[1], c[2], c[3], c[4], c[5], c[6],
                                 c[7], c[8]);
  if (cov == NULL) {
    return NULL;
  }
  PyObject * out = Py_BuildValue("(LdddN)", (long long)stamp_ns(&m->header.stamp),
                                 m->linear_acceleration.x, m->linear_acceleration.y,
                                 m->linear_acceleration.z, cov);
  return out;
}

static PyObject * reader_take(Reader * self, PyObject * Py_UNUSED(ignored))
{
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Reader is destroyed");
    return NULL;
  }
  rmw_message_info_t info;
  atomic_store_explicit(&self->pending, 0, memory_order_relaxed);   /* before: see on_message */
  if (self->kind == KIND_SERIALIZED) {
    rcl_ret_t rc = rcl_take_serialized_message(&self->sub, &self->msg.ser, &info, NULL);
    if (rc == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
      Py_RETURN_NONE;
    }
    if (rc != RCL_RET_OK) {
      return rcl_error("rcl_take_serialized_message", rc);
    }
    return PyBytes_FromStringAndSize((const char *)self->msg.ser.buffer,
                                     (Py_ssize_t)self->msg.ser.buffer_length);
  }
  rcl_ret_t rc = rcl_take(&self->sub, message_ptr(&self->msg, self->kind), &info, NULL);
  if (rc == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
    Py_RETURN_NONE;
  }
  if (rc != RCL_RET_OK) {
    return rcl_error("rcl_take", rc);
  }
  if (self->kind == KIND_JOINT_STATE) {
    return joint_state_tuple(&self->msg.js);
  }
  if (self->kind == KIND_IMU) {
    return imu_tuple(&self->msg.imu);
  }
  const geometry_msgs__msg__Wrench * w = &self->msg.wrench.wrench;
  return Py_BuildValue("(Ldddddd)", (long long)stamp_ns(&self->msg.wrench.header.stamp), w->force.x,
                       w->force.y, w->force.z, w->torque.x, w->torque.y, w->torque.z);
}

static PyObject * reader_take_timed(Reader * self, PyObject * Py_UNUSED(ignored))
{
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Reader is destroyed");
    return NULL;
  }
  if (self->kind != KIND_SERIALIZED) {
    PyErr_SetString(PyExc_ValueError, "take_timed: only a serialized Reader");
    return NULL;
  }
  rmw_message_info_t info = rmw_get_zero_initialized_message_info();
  atomic_store_explicit(&self->pending, 0, memory_order_relaxed);
  rcl_ret_t rc = rcl_take_serialized_message(&self->sub, &self->msg.ser, &info, NULL);
  if (rc == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
    Py_RETURN_NONE;
  }
  if (rc != RCL_RET_OK) {
    return rcl_error("rcl_take_serialized_message", rc);
  }
  return Py_BuildValue("(y#LL)", (const char *)self->msg.ser.buffer,
                       (Py_ssize_t)self->msg.ser.buffer_length,
                       (long long)info.source_timestamp, (long long)info.received_timestamp);
}

static PyObject * reader_publisher_count(Reader * self, PyObject * Py_UNUSED(ignored))
{
  size_t n = 0;
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Reader is destroyed");
    return NULL;
  }
  rcl_ret_t rc = rcl_subscription_get_publisher_count(&self->sub, &n);
  if (rc != RCL_RET_OK) {
    return rcl_error("rcl_subscription_get_publisher_count", rc);
  }
  return PyLong_FromSize_t(n);
}

/* Refuse (RuntimeError) to change an object another thread uses with the GIL released. */
static int not_busy(int busy, const char * what)
{
  if (busy) {
    PyErr_Format(PyExc_RuntimeError, "%s is in use by another thread (waiting)", what);
    return 0;
  }
  return 1;
}

static PyObject * reader_destroy(Reader * self, PyObject * Py_UNUSED(ignored))
{
  if (!not_busy(self->busy, "Reader")) {
    return NULL;
  }
  reader_fini(self);
  Py_RETURN_NONE;
}

static PyMethodDef reader_methods[] = {
  {"take", (PyCFunction)reader_take, METH_NOARGS,
   "The oldest message not yet taken, as a tuple, or None."},
  {"take_timed", (PyCFunction)reader_take_timed, METH_NOARGS,
   "Serialized: (bytes, source_ns, received_ns) of the oldest message, or None."},
  {"get_publisher_count", (PyCFunction)reader_publisher_count, METH_NOARGS,
   "How many publishers are matched."},
  {"destroy", (PyCFunction)reader_destroy, METH_NOARGS,
   "Destroy the subscription now (before its node)."},
  {NULL, NULL, 0, NULL}};

static PyTypeObject ReaderType = {
  PyVarObject_HEAD_INIT(NULL, 0)
  .tp_name = "mre_control.native._fastpath.Reader",
  .tp_basicsize = sizeof(Reader),
  .tp_flags = Py_TPFLAGS_DEFAULT,
  .tp_doc = "A control-path subscription in C on an rclpy node.",
  .tp_new = PyType_GenericNew,
  .tp_init = (initproc)reader_init,
  .tp_dealloc = (destructor)reader_dealloc,
  .tp_methods = reader_methods,
};

/* ---- Writer ------------------------------------------------------------------------ */

typedef struct
{
  PyObject_HEAD
  PyObject * owner;
  rcl_publisher_t * pub;
  int kind;
  int live;
  Message msg;
} Writer;

static void writer_fini(Writer * self)
{
  if (self->live) {
    message_fini(&self->msg, self->kind);
    self->live = 0;
  }
  Py_CLEAR(self->owner);
}

static int writer_init(Writer * self, PyObject * args, PyObject * kwds)
{
  static char * kwlist[] = {"owner", "publisher_pointer", "kind", "names", "frame_id", NULL};
  PyObject * owner, * ptr, * names = NULL;
  const char * kind_name, * frame_id = "";
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOs|Os", kwlist, &owner, &ptr, &kind_name,
                                   &names, &frame_id)) {
    return -1;
  }
  if (self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Writer already initialized");
    return -1;
  }
  int kind = parse_kind(kind_name);
  if (kind < 0) {
    return -1;
  }
  if (kind == KIND_SERIALIZED) {
    PyErr_SetString(PyExc_ValueError, "a Writer publishes joint_state or wrench (rclpy's "
                                      "publish takes serialized bytes)");
    return -1;
  }
  rcl_publisher_t * pub = pointer_of(ptr);
  if (pub == NULL) {
    return -1;
  }
  if (message_init(&self->msg, kind) != 0) {
    PyErr_NoMemory();
    return -1;
  }
  if (kind == KIND_JOINT_STATE && names != NULL && fill_names(&self->msg.js.name, names)) {
    message_fini(&self->msg, kind);
    return -1;
  }
  if (!rosidl_runtime_c__String__assign(&message_header(&self->msg, kind)->frame_id,
                                        frame_id)) {
    message_fini(&self->msg, kind);
    PyErr_NoMemory();
    return -1;
  }
  self->pub = pub;
  self->kind = kind;
  self->live = 1;
  Py_INCREF(owner);
  self->owner = owner;
  return 0;
}

static void writer_dealloc(Writer * self)
{
  writer_fini(self);
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static int writer_ready(Writer * self, int kind)
{
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "Writer is destroyed");
    return 0;
  }
  if (self->kind != kind) {
    PyErr_SetString(PyExc_TypeError, "this Writer publishes another message type");
    return 0;
  }
  return 1;
}

/* With the GIL held: a publish takes 10-50 us, and releasing the GIL for it let the
 * executor's thread take the GIL and keep it while the control path waited to go on
 * (measured). So no other thread can touch the message meanwhile. */
static PyObject * do_publish(Writer * self, const void * msg)
{
  rcl_ret_t rc = rcl_publish(self->pub, msg, NULL);
  if (rc != RCL_RET_OK) {
    return rcl_error("rcl_publish", rc);
  }
  Py_RETURN_NONE;
}

static PyObject * writer_publish_joint_state(Writer * self, PyObject * args)
{
  long long stamp;
  PyObject * p, * v, * e;
  if (!writer_ready(self, KIND_JOINT_STATE) ||
      !PyArg_ParseTuple(args, "LOOO", &stamp, &p, &v, &e)) {
    return NULL;
  }
  if (fill_doubles(&self->msg.js.position, p) || fill_doubles(&self->msg.js.velocity, v) ||
      fill_doubles(&self->msg.js.effort, e)) {
    return NULL;
  }
  set_stamp(&self->msg.js.header.stamp, stamp);
  return do_publish(self, &self->msg.js);
}

static PyObject * writer_publish_wrench(Writer * self, PyObject * args)
{
  long long stamp;
  geometry_msgs__msg__Wrench * w = &self->msg.wrench.wrench;
  if (!writer_ready(self, KIND_WRENCH) ||
      !PyArg_ParseTuple(args, "Ldddddd", &stamp, &w->force.x, &w->force.y, &w->force.z,
                        &w->torque.x, &w->torque.y, &w->torque.z)) {
    return NULL;
  }
  set_stamp(&self->msg.wrench.header.stamp, stamp);
  return do_publish(self, &self->msg.wrench);
}

static PyObject * writer_publish_imu(Writer * self, PyObject * args)
{
  long long stamp;
  geometry_msgs__msg__Vector3 * a = &self->msg.imu.linear_acceleration;
  if (!writer_ready(self, KIND_IMU) ||
      !PyArg_ParseTuple(args, "Lddd", &stamp, &a->x, &a->y, &a->z)) {
    return NULL;
  }
  set_stamp(&self->msg.imu.header.stamp, stamp);
  return do_publish(self, &self->msg.imu);
}

static PyObject * writer_republish(Writer * self, PyObject * Py_UNUSED(ignored))
{
  if (!writer_ready(self, self->kind)) {
    return NULL;
  }
  return do_publish(self, message_ptr(&self->msg, self->kind));
}

static PyObject * writer_destroy(Writer * self, PyObject * Py_UNUSED(ignored))
{
  writer_fini(self);
  Py_RETURN_NONE;
}

static PyMethodDef writer_methods[] = {
  {"republish", (PyCFunction)writer_republish, METH_NOARGS,
   "Publish the last message again, unchanged (a duplicate sample's answer)."},
  {"destroy", (PyCFunction)writer_destroy, METH_NOARGS,
   "Release the C message; the rclpy publisher stays its owner's."},
  {"publish_joint_state", (PyCFunction)writer_publish_joint_state, METH_VARARGS,
   "publish_joint_state(stamp_ns, position, velocity, effort)"},
  {"publish_wrench", (PyCFunction)writer_publish_wrench, METH_VARARGS,
   "publish_wrench(stamp_ns, fx, fy, fz, tx, ty, tz)"},
  {"publish_imu", (PyCFunction)writer_publish_imu, METH_VARARGS,
   "publish_imu(stamp_ns, ax, ay, az): linear acceleration [m/s^2]; no orientation "
   "or angular velocity (their covariances' first element is -1)"},
  {NULL, NULL, 0, NULL}};

static PyTypeObject WriterType = {
  PyVarObject_HEAD_INIT(NULL, 0)
  .tp_name = "mre_control.native._fastpath.Writer",
  .tp_basicsize = sizeof(Writer),
  .tp_flags = Py_TPFLAGS_DEFAULT,
  .tp_doc = "Publishes on an rclpy publisher from a preallocated C message.",
  .tp_new = PyType_GenericNew,
  .tp_init = (initproc)writer_init,
  .tp_dealloc = (destructor)writer_dealloc,
  .tp_methods = writer_methods,
};

/* ---- WaitSet ----------------------------------------------------------------------- */

/* Two ways to wait. rcl_wait (``events=False``) attaches and detaches every reader on
 * every call, and on Fast DDS even a zero timeout costs a timed wait in the middleware
 * (90 us here). With ``events`` (the default where the rmw supports it), the
 * middleware's new-message callback counts each reader's messages and signals the
 * Notifier: a look at the readers is a few atomic loads, and a wait is one condition
 * variable, woken by the thread that delivered the message. */
typedef struct Notifier
{
  pthread_mutex_t mutex;
  pthread_cond_t cond;      /* on CLOCK_MONOTONIC */
  int waiting;              /* a thread sleeps on cond */
  unsigned long long quiet; /* ... and these readers' messages do not end its sleep */
  atomic_int woken;         /* wake() was called */
} Notifier;

/* The middleware's callback (its thread, or the publisher's for a reader in the same
 * process): ``n`` new messages. The count is raised before the signal; a take clears it
 * before it takes, so a message that arrives after the last take of a round always
 * leaves a count behind (the next wait returns at once), and at worst a wait returns
 * for a message already taken (the take then finds nothing). The callback is set once
 * per reader and stays until the reader goes: WaitSets come and go by swapping the
 * notifier under cb_lock (taking the callback off and on again lost it for good now
 * and then, with rclpy's EventsExecutor in the same process). */
static void on_message(const void * user_data, size_t n)
{
  Reader * r = (Reader *)user_data;
  atomic_fetch_add_explicit(&r->pending, n ? n : 1, memory_order_release);
  pthread_mutex_lock(&r->cb_lock);
  Notifier * nt = r->notifier;
  if (nt != NULL) {
    pthread_mutex_lock(&nt->mutex);
    if (nt->waiting && !(nt->quiet & r->bit)) {
      pthread_cond_signal(&nt->cond);
    }
    pthread_mutex_unlock(&nt->mutex);
  }
  pthread_mutex_unlock(&r->cb_lock);
}

static void set_notifier(Reader * r, Notifier * nt, unsigned long long bit)
{
  pthread_mutex_lock(&r->cb_lock);
  r->notifier = nt;
  r->bit = bit;
  pthread_mutex_unlock(&r->cb_lock);
}

/* Attach ``r`` to ``nt``: the rmw's callback is set at the first attach. 0, or -1 (the
 * rmw refused; ``*rc`` says why). */
static int announce(Reader * r, Notifier * nt, unsigned long long bit, rcl_ret_t * rc)
{
  set_notifier(r, nt, bit);
  if (!r->announced) {
    *rc = rcl_subscription_set_on_new_message_callback(&r->sub, on_message, r);
    if (*rc != RCL_RET_OK) {
      set_notifier(r, NULL, 0);
      return -1;
    }
    r->announced = 1;
  }
  return 0;
}

/* Before the subscription goes (rmw: no call is running once this returns). */
static void unannounce(Reader * r)
{
  if (r->announced) {
    rcl_ret_t rc = rcl_subscription_set_on_new_message_callback(&r->sub, NULL, NULL);
    (void)rc;
    rcl_reset_error();
    r->announced = 0;
  }
  r->notifier = NULL;
  pthread_mutex_destroy(&r->cb_lock);
}

typedef struct
{
  PyObject_HEAD
  PyObject * owner;
  PyObject * readers;   /* tuple of Reader */
  Reader * r[62];       /* the same, for the wait without the GIL */
  Py_ssize_t n;
  int events;           /* waiting on the readers' callbacks (else on rcl_wait) */
  Notifier nt;          /* events */
  rcl_wait_set_t ws;    /* rcl_wait */
  rcl_guard_condition_t wake;   /* rcl_wait: triggered by wake(), from any thread */
  int live;
  int busy;   /* waiting with the GIL released */
} WaitSet;

static void waitset_fini(WaitSet * self)
{
  if (self->live) {
    if (self->events) {
      for (Py_ssize_t i = 0; i < self->n; ++i) {
        if (self->r[i]->live) {
          set_notifier(self->r[i], NULL, 0);
        }
      }
      pthread_cond_destroy(&self->nt.cond);
      pthread_mutex_destroy(&self->nt.mutex);
    } else {
      rcl_ret_t rc = rcl_wait_set_fini(&self->ws);
      rc = rcl_guard_condition_fini(&self->wake);
      (void)rc;
      rcl_reset_error();
    }
    self->live = 0;
  }
  Py_CLEAR(self->readers);
  Py_CLEAR(self->owner);
}

static int notifier_init(Notifier * nt)
{
  pthread_condattr_t attr;
  if (pthread_condattr_init(&attr) != 0) {
    return -1;
  }
  int bad = pthread_condattr_setclock(&attr, CLOCK_MONOTONIC) != 0
            || pthread_cond_init(&nt->cond, &attr) != 0;
  pthread_condattr_destroy(&attr);
  if (bad) {
    return -1;
  }
  if (pthread_mutex_init(&nt->mutex, NULL) != 0) {
    pthread_cond_destroy(&nt->cond);
    return -1;
  }
  nt->waiting = 0;
  nt->quiet = 0;
  atomic_init(&nt->woken, 0);
  return 0;
}

/* events: attach every reader; 0, or -1 with the readers left detached and
 * ``*unsupported`` set when the rmw has no such callback. */
static int attach_all(WaitSet * self, int * unsupported)
{
  for (Py_ssize_t i = 0; i < self->n; ++i) {
    rcl_ret_t rc = RCL_RET_OK;
    if (announce(self->r[i], &self->nt, 1ULL << i, &rc) != 0) {
      for (Py_ssize_t j = 0; j < i; ++j) {
        set_notifier(self->r[j], NULL, 0);
      }
      *unsupported = rc == RCL_RET_UNSUPPORTED;
      if (*unsupported) {
        rcl_reset_error();
      } else {
        rcl_error("rcl_subscription_set_on_new_message_callback", rc);
      }
      return -1;
    }
  }
  return 0;
}

static int rcl_waitset_init(WaitSet * self, rcl_context_t * context)
{
  self->wake = rcl_get_zero_initialized_guard_condition();
  rcl_ret_t rc = rcl_guard_condition_init(&self->wake, context,
                                          rcl_guard_condition_get_default_options());
  if (rc != RCL_RET_OK) {
    rcl_error("rcl_guard_condition_init", rc);
    return -1;
  }
  self->ws = rcl_get_zero_initialized_wait_set();
  rc = rcl_wait_set_init(&self->ws, (size_t)self->n, 1, 0, 0, 0, 0, context,
                         rcl_get_default_allocator());
  if (rc != RCL_RET_OK) {
    (void)rcl_guard_condition_fini(&self->wake);
    rcl_error("rcl_wait_set_init", rc);
    return -1;
  }
  return 0;
}

static int waitset_init(WaitSet * self, PyObject * args, PyObject * kwds)
{
  static char * kwlist[] = {"owner", "context_pointer", "readers", "events", NULL};
  PyObject * owner, * ptr, * readers;
  int events = 1;
  if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOO|p", kwlist, &owner, &ptr, &readers,
                                   &events)) {
    return -1;
  }
  if (self->live) {
    PyErr_SetString(PyExc_RuntimeError, "WaitSet already initialized");
    return -1;
  }
  rcl_context_t * context = pointer_of(ptr);
  if (context == NULL) {
    return -1;
  }
  PyObject * tuple = PySequence_Tuple(readers);
  if (tuple == NULL) {
    return -1;
  }
  Py_ssize_t n = PyTuple_GET_SIZE(tuple);
  if (n < 1 || n > 62) {
    Py_DECREF(tuple);
    PyErr_SetString(PyExc_ValueError, "a WaitSet takes 1 to 62 readers");
    return -1;
  }
  for (Py_ssize_t i = 0; i < n; ++i) {
    PyObject * item = PyTuple_GET_ITEM(tuple, i);
    PyObject * type = PyExc_ValueError;
    const char * bad = NULL;
    if (!PyObject_TypeCheck(item, &ReaderType)) {
      type = PyExc_TypeError;
      bad = "readers must be Reader objects";
    } else if (!((Reader *)item)->live) {
      type = PyExc_RuntimeError;
      bad = "a Reader is destroyed";
    } else if (events && ((Reader *)item)->notifier != NULL) {
      bad = "a Reader is in another WaitSet (destroy that one first)";
    }
    for (Py_ssize_t j = 0; bad == NULL && j < i; ++j) {
      if (PyTuple_GET_ITEM(tuple, j) == item) {
        bad = "a Reader is given twice";
      }
    }
    if (bad != NULL) {
      Py_DECREF(tuple);
      PyErr_SetString(type, bad);
      return -1;
    }
    self->r[i] = (Reader *)item;
  }
  self->n = n;
  if (events) {
    if (notifier_init(&self->nt) != 0) {
      Py_DECREF(tuple);
      PyErr_SetString(PyExc_OSError, "WaitSet: pthread mutex or condition variable");
      return -1;
    }
    int unsupported = 0;
    if (attach_all(self, &unsupported) != 0) {
      pthread_cond_destroy(&self->nt.cond);
      pthread_mutex_destroy(&self->nt.mutex);
      if (!unsupported) {
        Py_DECREF(tuple);
        return -1;
      }
      events = 0;             /* this rmw has no callbacks: rcl_wait, as asked without */
    }
  }
  if (!events && rcl_waitset_init(self, context) != 0) {
    Py_DECREF(tuple);
    return -1;
  }
  self->events = events;
  self->live = 1;
  self->readers = tuple;
  Py_INCREF(owner);
  self->owner = owner;
  return 0;
}

static void waitset_dealloc(WaitSet * self)
{
  waitset_fini(self);
  Py_TYPE(self)->tp_free((PyObject *)self);
}

static inline void cpu_relax(void)
{
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  __asm__ volatile("yield");
#endif
}

/* events: the readers with announced messages (no lock, no GIL needed). */
static unsigned long long ready_mask(const WaitSet * self)
{
  unsigned long long mask = 0;
  for (Py_ssize_t i = 0; i < self->n; ++i) {
    if (atomic_load_explicit(&self->r[i]->pending, memory_order_acquire)) {
      mask |= 1ULL << i;
    }
  }
  return mask;
}

/* events, without the GIL: sleep until a reader outside ``quiet`` has a message, wake(),
 * or ``sleep_end``; then poll until ``end``. Returns every reader with messages. */
static unsigned long long events_wait(WaitSet * self, int64_t sleep_end, int64_t end,
                                      unsigned long long quiet)
{
  Notifier * nt = &self->nt;
  unsigned long long mask = 0;
  pthread_mutex_lock(&nt->mutex);
  nt->waiting = 1;
  nt->quiet = quiet;
  while (!((mask = ready_mask(self)) & ~quiet) && !atomic_load(&nt->woken)) {
    if (sleep_end <= monotonic_ns()) {
      break;
    }
    struct timespec at = {(time_t)(sleep_end / 1000000000LL), (long)(sleep_end % 1000000000LL)};
    if (pthread_cond_timedwait(&nt->cond, &nt->mutex, &at) == ETIMEDOUT) {
      mask = ready_mask(self);
      break;
    }
  }
  nt->waiting = 0;
  nt->quiet = 0;
  pthread_mutex_unlock(&nt->mutex);
  while (!(mask & ~quiet) && !atomic_load_explicit(&nt->woken, memory_order_relaxed)
         && monotonic_ns() < end) {
    cpu_relax();
    mask = ready_mask(self);
  }
  atomic_store(&nt->woken, 0);
  return mask;
}

/* rcl_wait, without the GIL: one wait until ``sleep_end``, then zero-timeout waits until
 * ``end``. Returns the mask, or -1 with ``*err`` set. */
static long long rcl_wait_until(WaitSet * self, int64_t sleep_end, int64_t end, rcl_ret_t * err)
{
  int64_t timeout = sleep_end - monotonic_ns();
  for (;;) {
    rcl_ret_t rc = rcl_wait_set_clear(&self->ws);
    for (Py_ssize_t i = 0; rc == RCL_RET_OK && i < self->n; ++i) {
      rc = rcl_wait_set_add_subscription(&self->ws, &self->r[i]->sub, NULL);
    }
    if (rc == RCL_RET_OK) {
      rc = rcl_wait_set_add_guard_condition(&self->ws, &self->wake, NULL);
    }
    if (rc == RCL_RET_OK) {
      rc = rcl_wait(&self->ws, timeout < 0 ? 0 : timeout);
    }
    if (rc == RCL_RET_OK) {
      unsigned long long mask = 0;
      for (Py_ssize_t i = 0; i < self->n; ++i) {
        if (self->ws.subscriptions[i] != NULL) {
          mask |= 1ULL << i;
        }
      }
      return (long long)mask;
    }
    if (rc != RCL_RET_TIMEOUT) {
      *err = rc;
      return -1;
    }
    if (monotonic_ns() >= end) {
      return 0;
    }
    timeout = 0;
  }
}

static PyObject * waitset_wait(WaitSet * self, PyObject * args)
{
  long long timeout_ns, spin_ns = 0;
  unsigned long long quiet = 0;
  if (!PyArg_ParseTuple(args, "L|LK", &timeout_ns, &spin_ns, &quiet)) {
    return NULL;
  }
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "WaitSet is destroyed");
    return NULL;
  }
  if (!not_busy(self->busy, "WaitSet")) {
    return NULL;
  }
  for (Py_ssize_t i = 0; i < self->n; ++i) {
    if (!self->r[i]->live) {
      PyErr_SetString(PyExc_RuntimeError, "a Reader of this WaitSet is destroyed");
      return NULL;
    }
  }
  if (timeout_ns < 0) {
    timeout_ns = 0;
  }
  if (spin_ns < 0) {
    spin_ns = 0;
  }
  if (self->events) {      /* a look needs neither the lock nor the GIL released */
    unsigned long long mask = ready_mask(self);
    if ((mask & ~quiet) || timeout_ns == 0 || atomic_exchange(&self->nt.woken, 0)) {
      return PyLong_FromUnsignedLongLong(mask);
    }
  }
  int64_t end = monotonic_ns() + timeout_ns;
  int64_t sleep_end = end - (spin_ns < timeout_ns ? spin_ns : timeout_ns);
  long long mask;
  rcl_ret_t err = RCL_RET_OK;
  self->busy = 1;
  for (Py_ssize_t i = 0; i < self->n; ++i) {
    self->r[i]->busy += 1;
  }
  Py_BEGIN_ALLOW_THREADS
  mask = self->events ? (long long)events_wait(self, sleep_end, end, quiet)
                      : rcl_wait_until(self, sleep_end, end, &err);
  Py_END_ALLOW_THREADS
  for (Py_ssize_t i = 0; i < self->n; ++i) {
    self->r[i]->busy -= 1;
  }
  self->busy = 0;
  if (mask < 0) {
    return rcl_error("rcl_wait", err);
  }
  return PyLong_FromUnsignedLongLong((unsigned long long)mask);
}

/* Thread-safe (rcl's guard condition; the notifier's lock): the point is to call it while
 * another thread waits. */
static PyObject * waitset_wake(WaitSet * self, PyObject * Py_UNUSED(ignored))
{
  if (!self->live) {
    PyErr_SetString(PyExc_RuntimeError, "WaitSet is destroyed");
    return NULL;
  }
  if (self->events) {
    pthread_mutex_lock(&self->nt.mutex);
    atomic_store(&self->nt.woken, 1);
    pthread_cond_signal(&self->nt.cond);
    pthread_mutex_unlock(&self->nt.mutex);
    Py_RETURN_NONE;
  }
  rcl_ret_t rc = rcl_trigger_guard_condition(&self->wake);
  if (rc != RCL_RET_OK) {
    return rcl_error("rcl_trigger_guard_condition", rc);
  }
  Py_RETURN_NONE;
}

static PyObject * waitset_destroy(WaitSet * self, PyObject * Py_UNUSED(ignored))
{
  if (!not_busy(self->busy, "WaitSet")) {
    return NULL;
  }
  waitset_fini(self);
  Py_RETURN_NONE;
}

static PyObject * waitset_get_events(WaitSet * self, void * Py_UNUSED(closure))
{
  return PyBool_FromLong(self->events);
}

static PyGetSetDef waitset_getset[] = {
  {"events", (getter)waitset_get_events, NULL,
   "True: waits on the middleware's new-message callbacks; False: on rcl_wait.", NULL},
  {NULL, NULL, NULL, NULL, NULL}};

static PyMethodDef waitset_methods[] = {
  {"wait", (PyCFunction)waitset_wait, METH_VARARGS,
   "wait(timeout_ns, spin_ns=0, quiet=0) -> int: bit i set when readers[i] has data; "
   "0 on timeout or wake(). The last spin_ns of the timeout are polled (GIL released). "
   "quiet: a bit mask of readers whose messages do not end the wait (events only; "
   "rcl_wait ends for any), though they are reported when it ends."},
  {"wake", (PyCFunction)waitset_wake, METH_NOARGS,
   "End the current (or the next) wait now; callable from any thread."},
  {"destroy", (PyCFunction)waitset_destroy, METH_NOARGS, "Destroy the wait set now."},
  {NULL, NULL, 0, NULL}};

static PyTypeObject WaitSetType = {
  PyVarObject_HEAD_INIT(NULL, 0)
  .tp_name = "mre_control.native._fastpath.WaitSet",
  .tp_basicsize = sizeof(WaitSet),
  .tp_flags = Py_TPFLAGS_DEFAULT,
  .tp_doc = "Waits on Readers with the GIL released.",
  .tp_new = PyType_GenericNew,
  .tp_init = (initproc)waitset_init,
  .tp_dealloc = (destructor)waitset_dealloc,
  .tp_methods = waitset_methods,
  .tp_getset = waitset_getset,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastpath",
                                    "The control path's messages in C on rcl.", -1, NULL,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastpath(void)
{
  PyTypeObject * types[] = {&ReaderType, &WriterType, &WaitSetType};
  const char * names[] = {"Reader", "Writer", "WaitSet"};
  PyObject * m = PyModule_Create(&module);
  if (m == NULL) {
    return NULL;
  }
  for (int i = 0; i < 3; ++i) {
    if (PyType_Ready(types[i]) < 0 || PyModule_AddObjectRef(m, names[i], (PyObject *)types[i])) {
      Py_DECREF(m);
      return NULL;
    }
  }
  return m;
}
