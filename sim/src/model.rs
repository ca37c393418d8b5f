//! The robot description: a URDF reader and the fixed-link merge.
//!
//! rapier3d-urdf keeps every fixed link as its own body and can weld the upper body to the
//! world (docs/sim.md), so keyest reads the URDF itself and folds each fixed link into its
//! parent before anything reaches rapier: the joint origin is composed into the child's
//! collisions and child joints, and the masses are summed with the parallel-axis theorem
//! (parry's `MassProperties` addition). What is left is a tree of bodies joined by revolute
//! joints only: 13 bodies and 12 leg joints for Wukong-IV.

use rapier3d::math::{Pose, Real, Rotation, Vector};
use rapier3d::prelude::MassProperties;
use std::collections::HashMap;
use std::path::Path;

/// A URDF file that could not be read or does not describe a loadable robot.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("URDF is not valid XML: {0}")]
    Xml(#[from] roxmltree::Error),
    #[error("URDF element <{element}> of {owner:?}: {what}")]
    Invalid {
        element: &'static str,
        owner: String,
        what: String,
    },
    #[error("joint {joint:?} names unknown link {link:?}")]
    UnknownLink { joint: String, link: String },
    #[error("URDF has {0} root links (a robot needs exactly one)")]
    Roots(usize),
    #[error("joint {0:?} has type {1:?}; only fixed and revolute joints are supported")]
    JointType(String, String),
    #[error("actuated joint {0:?} is not a revolute joint of the URDF")]
    MissingJoint(String),
}

/// A primitive collision shape in URDF conventions (cylinder axis along z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Geometry {
    Box { half_extents: Vector },
    Cylinder { radius: Real, length: Real },
    Sphere { radius: Real },
}

/// One collision shape, placed in the frame of the body that now owns it.
#[derive(Debug, Clone)]
pub struct CollisionShape {
    /// Pose of the shape in its body's frame.
    pub pose: Pose,
    pub geometry: Geometry,
    /// The URDF link the shape came from (merging moves shapes between bodies; forbidden-contact
    /// termination names URDF links).
    pub source_link: String,
}

/// Limits and actuation of a revolute joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub lower_rad: Real,
    pub upper_rad: Real,
    pub effort_nm: Real,
    pub velocity_rad_s: Real,
}

/// One rigid body of the merged tree.
#[derive(Debug, Clone)]
pub struct Body {
    pub name: String,
    /// Index of the parent body; `None` for the floating base.
    pub parent: Option<usize>,
    /// Pose of this body's frame in its parent's frame at zero joint angle.
    pub origin_in_parent: Pose,
    /// Name of the revolute joint to the parent.
    pub joint_name: Option<String>,
    /// Joint axis in this body's frame (unit).
    pub joint_axis: Vector,
    pub joint_limits: Option<JointLimits>,
    /// Mass, centre of mass and inertia in this body's frame.
    pub mass_properties: MassProperties,
    pub collisions: Vec<CollisionShape>,
    /// URDF links folded into this body (itself first).
    pub merged_links: Vec<String>,
}

/// A robot after the fixed-link merge: bodies in topological order (parents first).
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub name: String,
    pub bodies: Vec<Body>,
}

impl RobotModel {
    /// Total mass of all bodies, kg.
    pub fn total_mass_kg(&self) -> Real {
        self.bodies.iter().map(|b| b.mass_properties.mass()).sum()
    }

    /// Index of the body carrying the named revolute joint.
    pub fn body_of_joint(&self, joint: &str) -> Option<usize> {
        self.bodies
            .iter()
            .position(|b| b.joint_name.as_deref() == Some(joint))
    }

    /// Index of the body that owns the named URDF link (itself or merged into it).
    pub fn body_of_link(&self, link: &str) -> Option<usize> {
        self.bodies
            .iter()
            .position(|b| b.merged_links.iter().any(|l| l == link))
    }

    /// Reads a URDF file and merges its fixed links.
    pub fn from_urdf_file(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_urdf_str(&text)
    }

    /// Parses URDF text and merges its fixed links.
    pub fn from_urdf_str(text: &str) -> Result<Self, ModelError> {
        let urdf = parse(text)?;
        merge_fixed(urdf)
    }
}

struct UrdfLink {
    name: String,
    mass: MassProperties,
    collisions: Vec<CollisionShape>,
}

struct UrdfJoint {
    name: String,
    revolute: bool,
    parent: String,
    child: String,
    origin: Pose,
    axis: Vector,
    limits: Option<JointLimits>,
}

struct Urdf {
    name: String,
    links: Vec<UrdfLink>,
    joints: Vec<UrdfJoint>,
}

fn attr_f(
    node: roxmltree::Node,
    name: &str,
    element: &'static str,
    owner: &str,
) -> Result<Real, ModelError> {
    let text = node.attribute(name).ok_or_else(|| ModelError::Invalid {
        element,
        owner: owner.to_string(),
        what: format!("missing attribute {name}"),
    })?;
    text.trim()
        .parse::<Real>()
        .map_err(|_| ModelError::Invalid {
            element,
            owner: owner.to_string(),
            what: format!("attribute {name}={text:?} is not a number"),
        })
}

fn parse_vec3(
    text: Option<&str>,
    default: Vector,
    element: &'static str,
    owner: &str,
) -> Result<Vector, ModelError> {
    let Some(text) = text else { return Ok(default) };
    let v: Result<Vec<Real>, _> = text.split_whitespace().map(str::parse::<Real>).collect();
    match v.as_deref() {
        Ok([x, y, z]) => Ok(Vector::new(*x, *y, *z)),
        _ => Err(ModelError::Invalid {
            element,
            owner: owner.to_string(),
            what: format!("{text:?} is not three numbers"),
        }),
    }
}

/// `<origin xyz rpy>` as a pose; URDF's rpy is fixed-axis roll, pitch, yaw: R = Rz·Ry·Rx.
fn parse_origin(parent: roxmltree::Node, owner: &str) -> Result<Pose, ModelError> {
    let Some(o) = parent.children().find(|n| n.has_tag_name("origin")) else {
        return Ok(Pose::IDENTITY);
    };
    let xyz = parse_vec3(o.attribute("xyz"), Vector::ZERO, "origin", owner)?;
    let rpy = parse_vec3(o.attribute("rpy"), Vector::ZERO, "origin", owner)?;
    let rot = Rotation::from_euler(rapier3d::glamx::EulerRot::ZYX, rpy.z, rpy.y, rpy.x);
    Ok(Pose::from_parts(xyz, rot))
}

fn parse(text: &str) -> Result<Urdf, ModelError> {
    let doc = roxmltree::Document::parse(text)?;
    let robot = doc.root_element();
    let name = robot.attribute("name").unwrap_or("robot").to_string();
    let mut links = Vec::new();
    let mut joints = Vec::new();
    for node in robot.children().filter(|n| n.is_element()) {
        if node.has_tag_name("link") {
            links.push(parse_link(node)?);
        } else if node.has_tag_name("joint") {
            joints.push(parse_joint(node)?);
        }
    }
    Ok(Urdf {
        name,
        links,
        joints,
    })
}

/// `<link>`: its mass properties and primitive collision shapes.
fn parse_link(node: roxmltree::Node) -> Result<UrdfLink, ModelError> {
    let lname = node.attribute("name").unwrap_or_default().to_string();
    let mass = match node.children().find(|n| n.has_tag_name("inertial")) {
        Some(inertial) => parse_inertial(inertial, &lname)?,
        None => MassProperties::default(),
    };
    let mut collisions = Vec::new();
    for c in node.children().filter(|n| n.has_tag_name("collision")) {
        let pose = parse_origin(c, &lname)?;
        let Some(geo) = c.children().find(|n| n.has_tag_name("geometry")) else {
            continue;
        };
        let Some(shape) = geo.children().find(|n| n.is_element()) else {
            continue;
        };
        collisions.push(CollisionShape {
            pose,
            geometry: parse_geometry(shape, &lname)?,
            source_link: lname.clone(),
        });
    }
    Ok(UrdfLink {
        name: lname,
        mass,
        collisions,
    })
}

/// `<inertial>`: mass at the origin's translation, the inertia rotated from the inertial
/// frame into the link frame. No mass: the default (massless) properties.
fn parse_inertial(inertial: roxmltree::Node, lname: &str) -> Result<MassProperties, ModelError> {
    let origin = parse_origin(inertial, lname)?;
    let m = inertial
        .children()
        .find(|n| n.has_tag_name("mass"))
        .map(|n| attr_f(n, "value", "mass", lname))
        .transpose()?
        .unwrap_or(0.0);
    let Some(i) = inertial.children().find(|n| n.has_tag_name("inertia")) else {
        return Ok(MassProperties::default());
    };
    let g = |k| attr_f(i, k, "inertia", lname);
    let (ixx, iyy, izz) = (g("ixx")?, g("iyy")?, g("izz")?);
    let (ixy, ixz, iyz) = (g("ixy")?, g("ixz")?, g("iyz")?);
    let inertia = rapier3d::math::Matrix::from_cols(
        Vector::new(ixx, ixy, ixz),
        Vector::new(ixy, iyy, iyz),
        Vector::new(ixz, iyz, izz),
    );
    let r = rapier3d::math::Matrix::from_quat(origin.rotation);
    let inertia = r * inertia * r.transpose();
    Ok(if m > 0.0 {
        MassProperties::with_inertia_matrix(origin.translation, m, inertia)
    } else {
        MassProperties::default()
    })
}

/// A collision `<geometry>`'s shape: box, cylinder or sphere (meshes are refused).
fn parse_geometry(shape: roxmltree::Node, lname: &str) -> Result<Geometry, ModelError> {
    Ok(match shape.tag_name().name() {
        "box" => Geometry::Box {
            half_extents: parse_vec3(shape.attribute("size"), Vector::ZERO, "box", lname)? * 0.5,
        },
        "cylinder" => Geometry::Cylinder {
            radius: attr_f(shape, "radius", "cylinder", lname)?,
            length: attr_f(shape, "length", "cylinder", lname)?,
        },
        "sphere" => Geometry::Sphere {
            radius: attr_f(shape, "radius", "sphere", lname)?,
        },
        other => {
            return Err(ModelError::Invalid {
                element: "geometry",
                owner: lname.to_string(),
                what: format!("unsupported collision geometry <{other}> (primitives only)"),
            })
        }
    })
}

/// `<joint>`: revolute (with its limits) or fixed; other types are refused.
fn parse_joint(node: roxmltree::Node) -> Result<UrdfJoint, ModelError> {
    let jname = node.attribute("name").unwrap_or_default().to_string();
    let kind = node.attribute("type").unwrap_or_default();
    let revolute = match kind {
        "revolute" => true,
        "fixed" => false,
        other => return Err(ModelError::JointType(jname, other.to_string())),
    };
    let link_of = |tag: &str| -> Result<String, ModelError> {
        node.children()
            .find(|n| n.has_tag_name(tag))
            .and_then(|n| n.attribute("link"))
            .map(str::to_string)
            .ok_or_else(|| ModelError::Invalid {
                element: "joint",
                owner: jname.clone(),
                what: format!("missing <{tag} link=..>"),
            })
    };
    let axis_node = node.children().find(|n| n.has_tag_name("axis"));
    let axis = parse_vec3(
        axis_node.and_then(|n| n.attribute("xyz")),
        Vector::X,
        "axis",
        &jname,
    )?;
    let limits = match node.children().find(|n| n.has_tag_name("limit")) {
        Some(l) if revolute => Some(JointLimits {
            lower_rad: attr_f(l, "lower", "limit", &jname)?,
            upper_rad: attr_f(l, "upper", "limit", &jname)?,
            effort_nm: attr_f(l, "effort", "limit", &jname)?,
            velocity_rad_s: attr_f(l, "velocity", "limit", &jname)?,
        }),
        _ => None,
    };
    Ok(UrdfJoint {
        origin: parse_origin(node, &jname)?,
        parent: link_of("parent")?,
        child: link_of("child")?,
        name: jname,
        revolute,
        axis: axis.normalize_or(Vector::X),
        limits,
    })
}

/// How a link is reached while walking the tree: (parent body, parent link's pose in that
/// body, the joint).
type Via<'a> = (usize, Pose, &'a UrdfJoint);

fn merge_fixed(urdf: Urdf) -> Result<RobotModel, ModelError> {
    let index: HashMap<&str, usize> = urdf
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| (l.name.as_str(), i))
        .collect();
    for j in &urdf.joints {
        for l in [&j.parent, &j.child] {
            if !index.contains_key(l.as_str()) {
                return Err(ModelError::UnknownLink {
                    joint: j.name.clone(),
                    link: l.clone(),
                });
            }
        }
    }
    let roots: Vec<usize> = (0..urdf.links.len())
        .filter(|&i| !urdf.joints.iter().any(|j| j.child == urdf.links[i].name))
        .collect();
    if roots.len() != 1 {
        return Err(ModelError::Roots(roots.len()));
    }

    // Walk the tree from the root; `owner[link] = (body index, pose of link in body frame)`.
    let mut bodies: Vec<Body> = Vec::new();
    let mut stack: Vec<(usize, Option<Via>)> = vec![(roots[0], None)];
    let mut owner: HashMap<usize, (usize, Pose)> = HashMap::new();
    while let Some((li, via)) = stack.pop() {
        let link = &urdf.links[li];
        let (body, in_body) = match via {
            None => {
                bodies.push(new_body(link, None, Pose::IDENTITY, None));
                (bodies.len() - 1, Pose::IDENTITY)
            }
            Some((parent_body, parent_in_body, joint)) if joint.revolute => {
                let origin = parent_in_body * joint.origin;
                let mut b = new_body(link, Some(parent_body), origin, Some(joint));
                b.joint_axis = joint.axis;
                bodies.push(b);
                (bodies.len() - 1, Pose::IDENTITY)
            }
            Some((parent_body, parent_in_body, joint)) => {
                let in_body = parent_in_body * joint.origin;
                let b = &mut bodies[parent_body];
                b.mass_properties += link.mass.transform_by(&in_body);
                b.collisions
                    .extend(link.collisions.iter().map(|c| CollisionShape {
                        pose: in_body * c.pose,
                        ..c.clone()
                    }));
                b.merged_links.push(link.name.clone());
                (parent_body, in_body)
            }
        };
        owner.insert(li, (body, in_body));
        for j in urdf.joints.iter().filter(|j| j.parent == link.name).rev() {
            stack.push((index[j.child.as_str()], Some((body, in_body, j))));
        }
    }
    Ok(RobotModel {
        name: urdf.name,
        bodies,
    })
}

fn new_body(
    link: &UrdfLink,
    parent: Option<usize>,
    origin: Pose,
    joint: Option<&UrdfJoint>,
) -> Body {
    Body {
        name: link.name.clone(),
        parent,
        origin_in_parent: origin,
        joint_name: joint.map(|j| j.name.clone()),
        joint_axis: Vector::X,
        joint_limits: joint.and_then(|j| j.limits),
        mass_properties: link.mass,
        collisions: link.collisions.clone(),
        merged_links: vec![link.name.clone()],
    }
}
