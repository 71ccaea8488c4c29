# A SCARA-like arm with a prismatic quill (joint_3), standard DH:
# Rz(q+theta) Tz(d) Tx(a) Rx(alpha); the prismatic joint adds q to d.
name: prismatic_scara
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: joint_1, type: revolute,  theta: 0, d: 400, a: 325, alpha: 0,   lower: -130, upper: 130}
  - {name: joint_2, type: revolute,  theta: 0, d: 0,   a: 225, alpha: 180, lower: -145, upper: 145}
  - {name: joint_3, type: prismatic, theta: 0, d: 20,  a: 0,   alpha: 0,   lower: 0,    upper: 150}
  - {name: joint_4, type: revolute,  theta: 0, d: 50,  a: 0,   alpha: 0,   lower: -360, upper: 360}
